//! The metric computations, on the sorted series of [`crate::data`]. Every definition here
//! is documented in `docs/analysis.md`; the Python test re-implements the RMSE one.

use std::collections::BTreeMap;

use shoal_protocol::{Innovation, InnovationKind, ReferencePath};

use crate::chi2::{chi2_bounds_95, chi2_mean_bounds_95};
use crate::data::{DvlPoint, EstimatePoint, FixPoint, TruthPoint};
use crate::metrics::{
    Accuracy, ChiSquareStats, CrossTrack, FixResiduals, InnovationStats, WindowErrors,
};

/// Truth is interpolated only between samples at most this far apart (ns).
pub const MAX_TRUTH_GAP_NS: u64 = 1_000_000_000;
/// A DVL silent for longer than this (ns) is an outage, as is lost lock for at least as
/// long (shorter dropouts are single missed pings, not outages).
pub const DVL_OUTAGE_MIN_NS: u64 = 1_000_000_000;
/// A fix residual needs an estimate at most this much older than the fix (ns).
pub const FIX_RESIDUAL_MAX_AGE_NS: u64 = 1_000_000_000;

/// Nanoseconds to seconds.
pub(crate) fn secs(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

/// The error of one estimate against the interpolated truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorSample {
    /// Estimate stamp (ns).
    pub stamp_ns: u64,
    /// Estimate minus truth, north (m).
    pub north_m: f64,
    /// Estimate minus truth, east (m).
    pub east_m: f64,
    /// Estimate minus truth, down (m).
    pub down_m: f64,
    /// Horizontal error (m).
    pub error_m: f64,
    /// Horizontal NEES with the estimate's 2x2 covariance, `None` if not positive definite.
    pub nees: Option<f64>,
}

/// A window of stamps: `[start, end)`, or `[start, end]` when `end_inclusive`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Span {
    /// Start (ns).
    pub start_ns: u64,
    /// End (ns).
    pub end_ns: u64,
    /// Whether `end_ns` itself is inside.
    pub end_inclusive: bool,
}

impl Span {
    /// Whether `t` is inside.
    pub fn contains(&self, t: u64) -> bool {
        t >= self.start_ns && (t < self.end_ns || (self.end_inclusive && t == self.end_ns))
    }
}

/// Truth position at `t`, linear between the bracketing samples; `None` outside the truth
/// or across a gap over [`MAX_TRUTH_GAP_NS`].
pub fn truth_at(truth: &[TruthPoint], t: u64) -> Option<[f64; 3]> {
    let i = truth.partition_point(|p| p.stamp_ns <= t);
    if i == 0 {
        return None;
    }
    let a = &truth[i - 1];
    if a.stamp_ns == t {
        return Some([a.north_m, a.east_m, a.down_m]);
    }
    let b = truth.get(i)?;
    if b.stamp_ns - a.stamp_ns > MAX_TRUTH_GAP_NS {
        return None;
    }
    let w = (t - a.stamp_ns) as f64 / (b.stamp_ns - a.stamp_ns) as f64;
    Some([
        a.north_m + w * (b.north_m - a.north_m),
        a.east_m + w * (b.east_m - a.east_m),
        a.down_m + w * (b.down_m - a.down_m),
    ])
}

/// Horizontal NEES d' P^-1 d for a row-major 2x2 covariance (symmetrised).
pub fn nees_2d(d: [f64; 2], cov: [f64; 4]) -> Option<f64> {
    let (a, b, c) = (cov[0], 0.5 * (cov[1] + cov[2]), cov[3]);
    let det = a * c - b * b;
    if !(a > 0.0 && det > 0.0 && det.is_finite()) {
        return None;
    }
    let v = (c * d[0] * d[0] - 2.0 * b * d[0] * d[1] + a * d[1] * d[1]) / det;
    v.is_finite().then_some(v)
}

/// The error of every estimate that has truth around it.
pub fn error_series(truth: &[TruthPoint], estimates: &[EstimatePoint]) -> Vec<ErrorSample> {
    estimates
        .iter()
        .filter_map(|e| {
            let t = truth_at(truth, e.stamp_ns)?;
            let (n, ea, d) = (e.north_m - t[0], e.east_m - t[1], e.down_m - t[2]);
            Some(ErrorSample {
                stamp_ns: e.stamp_ns,
                north_m: n,
                east_m: ea,
                down_m: d,
                error_m: n.hypot(ea),
                nees: nees_2d([n, ea], e.cov_ne_m2),
            })
        })
        .collect()
}

/// DVL outages: bottom lock lost for at least [`DVL_OUTAGE_MIN_NS`] (from the first
/// unlocked message to the next locked one), or no DVL message for longer than that.
/// Sorted, overlapping ones merged.
pub fn dvl_outages(dvl: &[DvlPoint]) -> Vec<Span> {
    let mut out: Vec<Span> = Vec::new();
    let mut lost_since: Option<u64> = None;
    let mut prev: Option<u64> = None;
    for d in dvl {
        if let Some(p) = prev
            && d.stamp_ns - p > DVL_OUTAGE_MIN_NS
        {
            out.push(Span {
                start_ns: p,
                end_ns: d.stamp_ns,
                end_inclusive: false,
            });
        }
        match (d.bottom_lock, lost_since) {
            (false, None) => lost_since = Some(d.stamp_ns),
            (true, Some(s)) => {
                if d.stamp_ns - s >= DVL_OUTAGE_MIN_NS {
                    out.push(Span {
                        start_ns: s,
                        end_ns: d.stamp_ns,
                        end_inclusive: false,
                    });
                }
                lost_since = None;
            }
            _ => {}
        }
        prev = Some(d.stamp_ns);
    }
    if let (Some(s), Some(last)) = (lost_since, prev)
        && last - s >= DVL_OUTAGE_MIN_NS
    {
        // Never regained: the outage lasts to the last DVL message.
        out.push(Span {
            start_ns: s,
            end_ns: last,
            end_inclusive: true,
        });
    }
    out.sort_by_key(|s| s.start_ns);
    let mut merged: Vec<Span> = Vec::with_capacity(out.len());
    for s in out {
        match merged.last_mut() {
            Some(m) if s.start_ns <= m.end_ns => {
                if s.end_ns > m.end_ns || (s.end_ns == m.end_ns && s.end_inclusive) {
                    m.end_ns = s.end_ns;
                    m.end_inclusive = s.end_inclusive;
                }
            }
            _ => merged.push(s),
        }
    }
    merged
}

/// Fix intervals: from each fix's arrival to the next distinct arrival, the last one to
/// `end_ns` inclusive. Nothing before the first fix (filters initialise from it).
pub fn fix_intervals(fixes: &[FixPoint], end_ns: u64) -> Vec<Span> {
    let mut arrivals: Vec<u64> = fixes.iter().map(|f| f.arrival_ns).collect();
    arrivals.sort_unstable();
    arrivals.dedup();
    let mut out = Vec::with_capacity(arrivals.len());
    for (i, &a) in arrivals.iter().enumerate() {
        match arrivals.get(i + 1) {
            Some(&b) => out.push(Span {
                start_ns: a,
                end_ns: b,
                end_inclusive: false,
            }),
            None if end_ns >= a => out.push(Span {
                start_ns: a,
                end_ns,
                end_inclusive: true,
            }),
            None => {}
        }
    }
    out
}

/// Horizontal distance from (n, e) to the segment a-b.
fn point_segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p[0] - (a[0] + t * dx)).hypot(p[1] - (a[1] + t * dy))
}

/// Distance of every truth sample from the reference polyline (horizontal).
pub fn cross_track(truth: &[TruthPoint], path: &ReferencePath) -> Option<CrossTrack> {
    let pts: Vec<[f64; 2]> = path
        .north_m
        .iter()
        .zip(&path.east_m)
        .map(|(n, e)| [*n, *e])
        .collect();
    if pts.is_empty() || truth.is_empty() {
        return None;
    }
    let dist: Vec<f64> = truth
        .iter()
        .map(|t| {
            let p = [t.north_m, t.east_m];
            if pts.len() == 1 {
                return point_segment_distance(p, pts[0], pts[0]);
            }
            pts.windows(2)
                .map(|w| point_segment_distance(p, w[0], w[1]))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let n = dist.len() as f64;
    Some(CrossTrack {
        samples: dist.len() as u64,
        mean_m: dist.iter().sum::<f64>() / n,
        rms_m: (dist.iter().map(|d| d * d).sum::<f64>() / n).sqrt(),
        max_m: dist.iter().copied().fold(0.0, f64::max),
    })
}

/// The `p` quantile (0..=1) with linear interpolation between order statistics (numpy's
/// default), of a non-empty slice.
pub fn percentile(values: &[f64], p: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = p * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    v[lo] + (pos - lo as f64) * (v[hi] - v[lo])
}

fn rms(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut sum, mut n) = (0.0, 0usize);
    for v in values {
        sum += v * v;
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64).sqrt())
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Least-squares slope of `y` against `t` (seconds), `None` under 2 distinct times.
fn slope(samples: &[(f64, f64)]) -> Option<f64> {
    if samples.len() < 2 {
        return None;
    }
    let n = samples.len() as f64;
    let t0 = samples[0].0; // centring on the first time keeps large stamps exact
    let tm = samples.iter().map(|s| s.0 - t0).sum::<f64>() / n;
    let ym = samples.iter().map(|s| s.1).sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (t, y) in samples {
        let dt = t - t0 - tm;
        sxy += dt * (y - ym);
        sxx += dt * dt;
    }
    (sxx > 0.0).then(|| sxy / sxx)
}

/// Errors inside one window.
pub fn window_errors(errors: &[ErrorSample], span: &Span) -> WindowErrors {
    let inside: Vec<&ErrorSample> = errors
        .iter()
        .filter(|e| span.contains(e.stamp_ns))
        .collect();
    let pairs: Vec<(f64, f64)> = inside
        .iter()
        .map(|e| (secs(e.stamp_ns), e.error_m))
        .collect();
    WindowErrors {
        start_stamp_s: secs(span.start_ns),
        end_stamp_s: secs(span.end_ns),
        samples: inside.len() as u64,
        rmse_m: rms(inside.iter().map(|e| e.error_m)),
        max_error_m: inside.iter().map(|e| e.error_m).reduce(f64::max),
        start_error_m: inside.first().map(|e| e.error_m),
        final_error_m: inside.last().map(|e| e.error_m),
        growth_rate_mps: slope(&pairs),
    }
}

/// Accuracy of one model, `None` without error samples.
pub fn accuracy(errors: &[ErrorSample], outages: &[Span], fixes: &[FixPoint]) -> Option<Accuracy> {
    let last = errors.last()?;
    let e: Vec<f64> = errors.iter().map(|s| s.error_m).collect();
    let n = e.len() as f64;
    let (max_i, max) =
        e.iter()
            .copied()
            .enumerate()
            .fold((0, f64::NEG_INFINITY), |best, (i, v)| {
                if v > best.1 { (i, v) } else { best }
            });
    let intervals = fix_intervals(fixes, last.stamp_ns);
    let fix_windows: Vec<WindowErrors> =
        intervals.iter().map(|s| window_errors(errors, s)).collect();
    let outage_windows: Vec<WindowErrors> =
        outages.iter().map(|s| window_errors(errors, s)).collect();
    let growth = |pred: &dyn Fn(&Span) -> bool| {
        let rates: Vec<f64> = intervals
            .iter()
            .zip(&fix_windows)
            .filter(|(s, _)| pred(s))
            .filter_map(|(_, w)| w.growth_rate_mps)
            .collect();
        mean(&rates)
    };
    Some(Accuracy {
        samples: errors.len() as u64,
        rmse_horizontal_m: (e.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        mean_error_m: e.iter().sum::<f64>() / n,
        median_error_m: percentile(&e, 0.5),
        p95_error_m: percentile(&e, 0.95),
        max_error_m: max,
        max_error_stamp_s: secs(errors[max_i].stamp_ns),
        final_error_m: last.error_m,
        mse_north_m2: errors.iter().map(|s| s.north_m * s.north_m).sum::<f64>() / n,
        mse_east_m2: errors.iter().map(|s| s.east_m * s.east_m).sum::<f64>() / n,
        rmse_down_m: rms(errors.iter().map(|s| s.down_m)).unwrap_or(0.0),
        outage_rmse_m: if outages.is_empty() {
            None
        } else {
            rms(errors
                .iter()
                .filter(|s| outages.iter().any(|o| o.contains(s.stamp_ns)))
                .map(|s| s.error_m))
        },
        dead_reckoning_growth_rate_mps: growth(&|_| true),
        outage_dead_reckoning_growth_rate_mps: if outages.is_empty() {
            None
        } else {
            growth(&|s| outages.iter().any(|o| o.contains(s.start_ns)))
        },
        outages: outage_windows,
        fix_intervals: fix_windows,
    })
}

/// Statistics of normalised squared samples `(value, dof)` against chi-square; `None`
/// without samples.
pub fn chi_square_stats(samples: &[(f64, usize)]) -> Option<ChiSquareStats> {
    if samples.is_empty() {
        return None;
    }
    let n = samples.len();
    let values: Vec<f64> = samples.iter().map(|s| s.0).collect();
    let max_dof = samples.iter().map(|s| s.1).max().unwrap_or(1).max(1);
    let total_dof: usize = samples.iter().map(|s| s.1.max(1)).sum();
    // Per-sample bounds by dimension (1..=3 in practice): computed once each.
    let mut bounds: BTreeMap<usize, (f64, f64)> = BTreeMap::new();
    let (mut inside, mut above) = (0usize, 0usize);
    for &(v, dof) in samples {
        let (lo, hi) = *bounds
            .entry(dof.max(1))
            .or_insert_with(|| chi2_bounds_95(dof.max(1) as f64));
        if v > hi {
            above += 1;
        } else if v >= lo {
            inside += 1;
        }
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let (mlo, mhi) = chi2_mean_bounds_95(total_dof as f64, n);
    let (slo, shi) = bounds
        .get(&max_dof)
        .copied()
        .unwrap_or_else(|| chi2_bounds_95(max_dof as f64));
    Some(ChiSquareStats {
        dof: max_dof as u64,
        samples: n as u64,
        mean,
        median: percentile(&values, 0.5),
        mean_bound_low: mlo,
        mean_bound_high: mhi,
        mean_inside_bounds: (mlo..=mhi).contains(&mean),
        sample_bound_low: slo,
        sample_bound_high: shi,
        fraction_inside_95: inside as f64 / n as f64,
        fraction_above_95: above as f64 / n as f64,
    })
}

/// Horizontal NEES statistics of an error series.
pub fn nees_stats(errors: &[ErrorSample]) -> Option<ChiSquareStats> {
    let s: Vec<(f64, usize)> = errors
        .iter()
        .filter_map(|e| e.nees.map(|v| (v, 2)))
        .collect();
    chi_square_stats(&s)
}

/// The a-priori estimate for a fix: the latest at or before its stamp that was logged
/// before the fix arrived, at most [`FIX_RESIDUAL_MAX_AGE_NS`] older.
fn prior_estimate<'a>(estimates: &'a [EstimatePoint], fix: &FixPoint) -> Option<&'a EstimatePoint> {
    let i = estimates.partition_point(|e| e.stamp_ns <= fix.stamp_ns);
    estimates[..i]
        .iter()
        .rev()
        .take_while(|e| fix.stamp_ns - e.stamp_ns <= FIX_RESIDUAL_MAX_AGE_NS)
        .find(|e| e.log_time_ns <= fix.arrival_ns)
}

/// Residuals of the fixes against one model's a-priori estimates.
pub fn fix_residuals(fixes: &[FixPoint], estimates: &[EstimatePoint]) -> Option<FixResiduals> {
    let mut r: Vec<[f64; 2]> = Vec::new();
    let mut normalized: Vec<(f64, usize)> = Vec::new();
    for f in fixes {
        let Some(e) = prior_estimate(estimates, f) else {
            continue;
        };
        let d = [f.north_m - e.north_m, f.east_m - e.east_m];
        r.push(d);
        let c: [f64; 4] = std::array::from_fn(|k| e.cov_ne_m2[k] + f.cov_ne_m2[k]);
        if let Some(v) = nees_2d(d, c) {
            normalized.push((v, 2));
        }
    }
    if r.is_empty() {
        return None;
    }
    let n = r.len() as f64;
    let h: Vec<f64> = r.iter().map(|d| d[0].hypot(d[1])).collect();
    Some(FixResiduals {
        count: r.len() as u64,
        rms_horizontal_m: (h.iter().map(|v| v * v).sum::<f64>() / n).sqrt(),
        mean_horizontal_m: h.iter().sum::<f64>() / n,
        max_horizontal_m: h.iter().copied().fold(0.0, f64::max),
        mean_north_m: r.iter().map(|d| d[0]).sum::<f64>() / n,
        mean_east_m: r.iter().map(|d| d[1]).sum::<f64>() / n,
        normalized: chi_square_stats(&normalized),
    })
}

/// Normalised innovation elements y_i / sqrt(S_ii) of one message (those with S_ii > 0).
pub fn normalized_innovation(m: &Innovation) -> Vec<Option<f64>> {
    (0..m.dimension())
        .map(|i| {
            let s = m.variance(i);
            (s > 0.0).then(|| m.innovation[i] / s.sqrt())
        })
        .collect()
}

/// Innovation statistics of one model, one entry per kind present, in kind order.
pub fn innovation_stats(innovations: &[Innovation]) -> Vec<InnovationStats> {
    let mut by_kind: BTreeMap<InnovationKind, Vec<&Innovation>> = BTreeMap::new();
    for m in innovations {
        if let Ok(k) = m.kind() {
            by_kind.entry(k).or_default().push(m);
        }
    }
    by_kind
        .into_iter()
        .filter_map(|(kind, ms)| {
            let nis: Vec<(f64, usize)> = ms.iter().map(|m| (m.nis, m.dimension())).collect();
            let nis = chi_square_stats(&nis)?;
            let dim = ms.iter().map(|m| m.dimension()).max().unwrap_or(0);
            let gated = ms.iter().filter(|m| m.gated).count() as u64;
            let count = ms.len() as u64;
            let mut stats = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            for i in 0..dim {
                let y: Vec<f64> = ms
                    .iter()
                    .filter_map(|m| m.innovation.get(i).copied())
                    .collect();
                let z: Vec<f64> = ms
                    .iter()
                    .filter_map(|m| normalized_innovation(m).get(i).copied().flatten())
                    .collect();
                let zm = mean(&z).unwrap_or(0.0);
                let zs = if z.len() > 1 {
                    (z.iter().map(|v| (v - zm) * (v - zm)).sum::<f64>() / (z.len() - 1) as f64)
                        .sqrt()
                } else {
                    0.0
                };
                stats.0.push(mean(&y).unwrap_or(0.0));
                stats.1.push(rms(y.iter().copied()).unwrap_or(0.0));
                stats.2.push(zm);
                stats.3.push(zs);
            }
            Some(InnovationStats {
                kind: kind.as_str().to_owned(),
                unit: kind.unit().to_owned(),
                count,
                accepted: count - gated,
                gated,
                gated_fraction: gated as f64 / count as f64,
                nis,
                mean: stats.0,
                rms: stats.1,
                normalized_mean: stats.2,
                normalized_std: stats.3,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn tp(t_s: u64, n: f64, e: f64) -> TruthPoint {
        TruthPoint {
            stamp_ns: t_s * S,
            north_m: n,
            east_m: e,
            down_m: 0.0,
        }
    }

    #[test]
    fn truth_is_interpolated_never_extrapolated() {
        let truth = [tp(1, 0.0, 0.0), tp(2, 10.0, -2.0), tp(5, 0.0, 0.0)];
        assert_eq!(truth_at(&truth, S / 2), None);
        assert_eq!(truth_at(&truth, S), Some([0.0, 0.0, 0.0]));
        assert_eq!(truth_at(&truth, 1_250_000_000), Some([2.5, -0.5, 0.0]));
        assert_eq!(truth_at(&truth, 2 * S), Some([10.0, -2.0, 0.0]));
        assert_eq!(truth_at(&truth, 3 * S), None, "gap of 3 s");
        assert_eq!(truth_at(&truth, 5 * S), Some([0.0, 0.0, 0.0]));
        assert_eq!(truth_at(&truth, 6 * S), None);
    }

    #[test]
    fn nees_of_a_diagonal_covariance() {
        assert_eq!(nees_2d([1.0, 2.0], [1.0, 0.0, 0.0, 4.0]), Some(2.0));
        assert_eq!(nees_2d([1.0, 2.0], [0.0, 0.0, 0.0, 4.0]), None);
        assert_eq!(nees_2d([1.0, 2.0], [-1.0, 0.0, 0.0, -1.0]), None);
    }

    fn dvl(t_ms: u64, lock: bool) -> DvlPoint {
        DvlPoint {
            stamp_ns: t_ms * 1_000_000,
            bottom_lock: lock,
        }
    }

    #[test]
    fn outages_from_lock_and_gaps() {
        let mut d: Vec<DvlPoint> = (0..10).map(|i| dvl(i * 100, true)).collect();
        d.push(dvl(1000, false)); // single dropout: no outage
        d.push(dvl(1100, true));
        for i in 12..40 {
            d.push(dvl(i * 100, false)); // 1.2 s .. 3.9 s lost
        }
        d.push(dvl(4000, true));
        d.push(dvl(6500, true)); // silent 2.5 s
        d.push(dvl(6600, false));
        d.push(dvl(7700, false)); // lost to the end
        let o = dvl_outages(&d);
        assert_eq!(
            o,
            vec![
                // Lost 1.2-4.0 s, then silent to 6.5 s: one outage (touching spans merge).
                Span {
                    start_ns: 1_200_000_000,
                    end_ns: 6_500_000_000,
                    end_inclusive: false
                },
                Span {
                    start_ns: 6_600_000_000,
                    end_ns: 7_700_000_000,
                    end_inclusive: true
                },
            ]
        );
    }

    #[test]
    fn cross_track_of_a_square_path() {
        let path = ReferencePath {
            north_m: vec![0.0, 10.0, 10.0],
            east_m: vec![0.0, 0.0, 10.0],
            down_m: vec![0.0; 3],
            ..Default::default()
        };
        let truth = [tp(0, 5.0, 1.0), tp(1, 11.0, 5.0), tp(2, -3.0, -4.0)];
        let c = cross_track(&truth, &path).unwrap();
        assert_eq!(c.samples, 3);
        assert!((c.mean_m - (1.0 + 1.0 + 5.0) / 3.0).abs() < 1e-12);
        assert!((c.max_m - 5.0).abs() < 1e-12);
        assert!((c.rms_m - (27.0f64 / 3.0).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn percentiles_match_numpy() {
        let v = [3.0, 1.0, 4.0, 1.0, 5.0];
        assert_eq!(percentile(&v, 0.5), 3.0);
        assert!((percentile(&v, 0.95) - 4.8).abs() < 1e-12);
        assert_eq!(percentile(&[2.0], 0.95), 2.0);
    }

    #[test]
    fn slope_is_least_squares() {
        let s = slope(&[(100.0, 1.0), (101.0, 3.0), (102.0, 5.0)]).unwrap();
        assert!((s - 2.0).abs() < 1e-12);
        assert_eq!(slope(&[(1.0, 1.0)]), None);
        assert_eq!(slope(&[(1.0, 1.0), (1.0, 2.0)]), None);
    }
}
