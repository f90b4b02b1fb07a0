//! Readings of this process and machine from /proc, for `shoal bench` and `shoal soak`:
//! CPU time (per thread group too), resident memory, the hypervisor's steal.

use std::collections::BTreeMap;

/// utime + stime in seconds from a `/proc/.../stat` line (fields 14 and 15, counted after
/// the parenthesised command name, which may contain spaces).
fn stat_cpu_seconds(stat: &str) -> f64 {
    let after = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    // After ')' the state is field 3, so utime (14) is index 11 and stime (15) index 12.
    (ticks(11) + ticks(12)) / 100.0
}

/// CPU seconds (user + system) of this process, from /proc.
pub fn cpu_seconds() -> f64 {
    std::fs::read_to_string("/proc/self/stat").map_or(f64::NAN, |s| stat_cpu_seconds(&s))
}

/// CPU seconds per thread group of this process, from /proc/self/task: thread names with
/// their index removed (`shoal-worker-0` and `shoal-worker-1` are `shoal-worker`, Zenoh's
/// `rx-0` and `rx-1` are `rx`). On-CPU time does not count the time a thread waited for a
/// core, so the split says where the work goes even on a machine whose neighbours steal it.
pub fn thread_cpu_seconds() -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return out;
    };
    for task in tasks.flatten() {
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else {
            continue; // the thread ended
        };
        let name = stat
            .split_once('(')
            .and_then(|(_, rest)| rest.rsplit_once(')'))
            .map_or("", |(name, _)| name);
        let group = name
            .trim_end_matches(|c: char| c.is_ascii_digit())
            .trim_end_matches('-');
        let cpu = stat_cpu_seconds(&stat);
        if cpu.is_finite() {
            *out.entry(group.to_owned()).or_insert(0.0) += cpu;
        }
    }
    out
}

/// Microseconds of CPU per message for each thread group between two readings, for the
/// groups that used at least 1 % of the total.
pub fn cpu_us_per_message(
    a: &BTreeMap<String, f64>,
    b: &BTreeMap<String, f64>,
    messages: u64,
) -> BTreeMap<String, f64> {
    let used: BTreeMap<&String, f64> = b
        .iter()
        .map(|(k, v)| (k, v - a.get(k).copied().unwrap_or(0.0)))
        .collect();
    let total: f64 = used.values().sum();
    used.into_iter()
        .filter(|(_, v)| *v >= 0.01 * total && messages > 0)
        .map(|(k, v)| (k.clone(), 1e6 * v / messages as f64))
        .collect()
}

/// Machine-wide CPU time as (steal, total) jiffies from /proc/stat: on a shared VM the
/// hypervisor can take a large share of the cores ("steal"), which every figure of a run
/// then pays for, so the bench reports it.
pub fn machine_jiffies() -> (u64, u64) {
    let stat = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    let fields: Vec<u64> = stat
        .lines()
        .next()
        .filter(|l| l.starts_with("cpu "))
        .map(|l| {
            l.split_whitespace()
                .skip(1)
                .filter_map(|v| v.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    // user nice system idle iowait irq softirq steal (guest time is inside user).
    let total = fields.iter().take(8).sum();
    (fields.get(7).copied().unwrap_or(0), total)
}

/// Percentage of the machine's CPU time stolen by the hypervisor between two readings.
pub fn steal_percent(a: (u64, u64), b: (u64, u64)) -> f64 {
    let total = b.1.saturating_sub(a.1);
    if total == 0 {
        return f64::NAN;
    }
    100.0 * b.0.saturating_sub(a.0) as f64 / total as f64
}

/// Resident set size and its peak, MiB, from /proc.
pub fn rss_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kib| kib / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_readings_are_numbers() {
        let (steal, total) = machine_jiffies();
        assert!(total > 0 && steal <= total);
        assert!(steal_percent((0, 100), (5, 200)) == 5.0);
        assert!(steal_percent((0, 100), (0, 100)).is_nan());
        assert!(cpu_seconds() >= 0.0);
        let line = "42 (rx-1) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0";
        assert_eq!(stat_cpu_seconds(line), 3.0);
        assert_eq!(
            stat_cpu_seconds("42 (my (odd) name) S 1 2 3 4 5 6 7 8 9 10 1 2"),
            0.03
        );
        // This test's own threads are there, and the split divides the deltas.
        let threads = thread_cpu_seconds();
        assert!(!threads.is_empty() && threads.values().all(|v| *v >= 0.0));
        let a = BTreeMap::from([("rx".to_owned(), 1.0), ("idle".to_owned(), 5.0)]);
        let b = BTreeMap::from([
            ("rx".to_owned(), 3.0),
            ("idle".to_owned(), 5.0),
            ("shoal-logger".to_owned(), 1.0),
        ]);
        let split = cpu_us_per_message(&a, &b, 1_000_000);
        assert_eq!(split.len(), 2, "idle used nothing: {split:?}");
        assert_eq!((split["rx"], split["shoal-logger"]), (2.0, 1.0));
        let (rss, peak) = rss_mib();
        assert!(rss > 0.0 && peak >= rss);
    }
}
