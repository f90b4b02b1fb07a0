//! One vehicle's estimation pipeline, with no networking: the live service, replay and the
//! demo drive the same [`VehiclePipeline`] message by message, so that a replay of a log
//! reproduces the live estimates.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use shoal_estimator::{
    BatchScratch, ConfigError, DynamicConfig, DynamicCurrentModel, DynamicGmModel, DynamicModel,
    Ekf, EkfConfig, FixOutliers, IdentConfig, IdentError, Identifier, InnovationEvent, InsModel,
    KinematicBiasModel, KinematicConfig, KinematicModel, MeasurementKind, ModelError, ProcessModel,
    VehicleFilter, generalized_thrust,
};
use shoal_neural::NeuralModel;
use shoal_protocol::{
    Coefficients, Estimate, Id, Innovation, InnovationKind, MsgHeader, Telemetry,
    VehicleDescription, VehicleStatistics,
};

use crate::screen::{Screened, StampScreen, StampSettings};
use crate::stats::LatencyHistogram;

/// A process model the service can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    /// IMU-driven kinematic filter with accelerometer-bias states: the fair baseline.
    Kinematic,
    /// IMU-driven kinematic filter without bias states (the thesis' baseline).
    KinematicNobias,
    /// Strapdown INS: full attitude from the gyro, every noise density from the IMU's
    /// figures; the consistent kinematic filter.
    KinematicIns,
    /// Fossen 4-DOF dynamic model driven by the reported rotor commands.
    Dynamic,
    /// The dynamic model with water-current states.
    DynamicCurrent,
    /// The dynamic model with Gauss-Markov acceleration-error states (coloured model
    /// error): consistent on the nominal coefficients as well as on the true ones.
    DynamicGm,
    /// A trained network (`shoal train`) in place of the Fossen model, driven by the same
    /// generalized thrust.
    Neural,
}

impl ModelKind {
    /// Every model, in the order of the docs.
    pub const ALL: [Self; 7] = [
        Self::Kinematic,
        Self::KinematicNobias,
        Self::KinematicIns,
        Self::Dynamic,
        Self::DynamicCurrent,
        Self::DynamicGm,
        Self::Neural,
    ];

    /// The id used in keys (`estimate/<model>`) and logs.
    pub const fn id(self) -> &'static str {
        match self {
            Self::Kinematic => "kinematic",
            Self::KinematicNobias => "kinematic-nobias",
            Self::KinematicIns => "kinematic-ins",
            Self::Dynamic => "dynamic",
            Self::DynamicCurrent => "dynamic-current",
            Self::DynamicGm => "dynamic-gm",
            Self::Neural => "neural",
        }
    }
}

impl fmt::Display for ModelKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.id())
    }
}

impl FromStr for ModelKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|m| m.id() == s).ok_or_else(|| {
            let names: Vec<_> = Self::ALL.iter().map(|m| m.id()).collect();
            format!("unknown model {s:?} (known: {})", names.join(", "))
        })
    }
}

/// Why a pipeline could not be built.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The vehicle description does not suit a model.
    #[error("model {model}: {source}")]
    Model {
        /// Which model.
        model: ModelKind,
        /// Why.
        #[source]
        source: ModelError,
    },
    /// The filter settings are invalid.
    #[error("filter settings: {0}")]
    Filter(#[from] ConfigError),
    /// `neural` is configured but no network was loaded.
    #[error("model neural: no network loaded (set neural.model / --neural-model)")]
    NoNetwork,
    /// The identifier could not be built for this vehicle.
    #[error("identification: {0}")]
    Ident(#[from] IdentError),
}

/// Settings of every pipeline of a service (or replay).
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// Models run side by side.
    pub models: Vec<ModelKind>,
    /// Estimates per second per model, on the measurement clock.
    pub rate_hz: f64,
    /// EKF settings.
    pub filter: EkfConfig,
    /// Kinematic noise settings.
    pub kinematic: KinematicConfig,
    /// Dynamic noise settings.
    pub dynamic: DynamicConfig,
    /// The trained network of the `neural` model, cloned into each vehicle's filter.
    pub neural: Option<NeuralModel>,
    /// Emit one [`PipelineOutput::Innovation`] per measurement update and model.
    pub innovations: bool,
    /// Online identification of the hydrodynamic coefficients (`enabled` false: off). Its
    /// adopted sets are handed to the `dynamic`, `dynamic-current` and `dynamic-gm` filters.
    pub identification: IdentConfig,
    /// Stamp sanity and duplicate screening of every message before the filters.
    pub stamps: StampSettings,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            models: vec![ModelKind::Kinematic, ModelKind::Dynamic],
            rate_hz: 10.0,
            filter: EkfConfig::default(),
            kinematic: KinematicConfig::default(),
            dynamic: DynamicConfig::default(),
            neural: None,
            innovations: false,
            identification: IdentConfig {
                enabled: false,
                ..IdentConfig::default()
            },
            stamps: StampSettings::default(),
        }
    }
}

/// What the pipeline asks its driver to publish.
// Outputs live briefly in a reused Vec; boxing the large Estimate would allocate per estimate.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum PipelineOutput {
    /// A model's estimate, due on the publication grid.
    Estimate {
        /// Index into [`VehiclePipeline::models`].
        model: usize,
        /// The estimate (boxed: it is several times the size of the other variants, which
        /// would otherwise be copied at its size through the output buffer).
        estimate: Box<Estimate>,
        /// Stamp of the measurement whose processing made it due (latency reference).
        trigger_stamp_ns: u64,
    },
    /// One measurement update of one model (when [`PipelineConfig::innovations`]).
    Innovation {
        /// Index into [`VehiclePipeline::models`].
        model: usize,
        /// The message for `.../innovation/<model>`.
        innovation: Innovation,
    },
    /// A refit of the identifier (about 1 Hz of the measurement clock), for
    /// `.../coefficients`.
    Coefficients {
        /// The report.
        coefficients: Coefficients,
        /// Whether this set was handed to the dynamic filters.
        adopted: bool,
    },
}

struct ModelSlot {
    kind: ModelKind,
    id: Id,
    filter: Box<dyn VehicleFilter>,
    next_publish_ns: u64,
    seq: u32,
    innovation_seq: u32,
}

/// Counters of one vehicle's pipeline, summed over its models.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PipelineCounters {
    /// Telemetry messages handled.
    pub messages: u64,
    /// Measurement updates applied (all models).
    pub accepted: u64,
    /// Updates refused by the gate.
    pub gated: u64,
    /// Invalid measurements.
    pub invalid: u64,
    /// Late measurements older than the history (dropped).
    pub late_dropped: u64,
    /// Late measurements applied at their stamp.
    pub late_applied: u64,
    /// Filter resets by the divergence guard.
    pub resets: u64,
    /// Messages rejected for their stamp (zero, too far ahead or behind the vehicle's clock).
    pub rejected_stamp: u64,
    /// Messages dropped as duplicates.
    pub duplicates: u64,
    /// Vehicle clock resets adopted (the filters re-initialised).
    pub clock_resets: u64,
}

impl PipelineCounters {
    /// Adds another vehicle's counters (instance totals).
    pub fn add(&mut self, other: &Self) {
        self.messages += other.messages;
        self.accepted += other.accepted;
        self.gated += other.gated;
        self.invalid += other.invalid;
        self.late_dropped += other.late_dropped;
        self.late_applied += other.late_applied;
        self.resets += other.resets;
        self.rejected_stamp += other.rejected_stamp;
        self.duplicates += other.duplicates;
        self.clock_resets += other.clock_resets;
    }
}

/// One vehicle's filters, one per configured model, fed the same telemetry.
pub struct VehiclePipeline {
    vehicle: Id,
    description: Arc<VehicleDescription>,
    slots: Vec<ModelSlot>,
    period_ns: u64,
    messages: u64,
    innovations: bool,
    innovation_buf: Vec<InnovationEvent>,
    identifier: Option<Box<Identifier>>,
    /// Kept to rebuild the identifier on a clock reset.
    ident_config: Option<IdentConfig>,
    adopted_sets: u64,
    screen: StampScreen,
}

impl fmt::Debug for VehiclePipeline {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("VehiclePipeline")
            .field("vehicle", &self.vehicle)
            .field("models", &self.models())
            .finish()
    }
}

impl VehiclePipeline {
    /// Builds the filters of `config.models` for a vehicle described by `description`.
    pub fn new(
        vehicle: Id,
        description: Arc<VehicleDescription>,
        config: &PipelineConfig,
    ) -> Result<Self, PipelineError> {
        let mut slots = Vec::with_capacity(config.models.len());
        for &kind in &config.models {
            let mut filter = build_filter(kind, &description, config)?;
            filter.record_innovations(config.innovations);
            slots.push(ModelSlot {
                kind,
                id: Id::new(kind.id()).expect("model ids are valid ids"),
                filter,
                next_publish_ns: 0,
                seq: 0,
                innovation_seq: 0,
            });
        }
        let identifier = if config.identification.enabled {
            Some(Box::new(Identifier::new(
                &description,
                config.identification.clone(),
            )?))
        } else {
            None
        };
        let period_ns = (1e9 / config.rate_hz).round().max(1.0) as u64;
        Ok(Self {
            vehicle,
            description,
            slots,
            period_ns,
            messages: 0,
            innovations: config.innovations,
            innovation_buf: Vec::new(),
            identifier,
            ident_config: config
                .identification
                .enabled
                .then(|| config.identification.clone()),
            adopted_sets: 0,
            screen: StampScreen::new(&config.stamps),
        })
    }

    /// Screens a message before [`VehiclePipeline::handle`] (module `screen`; the verdict
    /// depends on the messages screened before, not on the filters). A rejected message is
    /// counted and must not be handled; on [`Screened::ClockReset`] the caller
    /// [`restart`](VehiclePipeline::restart)s the pipeline before handling the message
    /// ([`VehiclePipeline::handle_screened`] does both). `receive_ns` is the receive clock
    /// (wall clock live, log time in replay).
    pub fn screen(&mut self, msg: &Telemetry, receive_ns: u64) -> Screened {
        let verdict = self.screen.check(msg, receive_ns);
        if let Screened::Reject(reason) = verdict {
            tracing::debug!(kind = %msg.kind(), stamp_ns = msg.stamp_ns(), ?reason, "telemetry rejected by the stamp screen");
        }
        verdict
    }

    /// A copy of the stamp screen, to foresee verdicts without changing them.
    pub(crate) fn screen_copy(&self) -> StampScreen {
        self.screen.clone()
    }

    /// Handles `msg` as [`VehiclePipeline::screen`] judged it: not at all when rejected,
    /// after a [`restart`](VehiclePipeline::restart) on a clock reset.
    pub fn handle_screened(
        &mut self,
        verdict: Screened,
        msg: &Telemetry,
        out: &mut Vec<PipelineOutput>,
    ) {
        match verdict {
            Screened::Reject(_) => {}
            Screened::Accept => self.handle(msg, out),
            Screened::ClockReset => {
                tracing::warn!(
                    stamp_ns = msg.stamp_ns(),
                    "the vehicle's clock changed: filters re-initialised on the new clock"
                );
                self.restart();
                self.handle(msg, out);
            }
        }
    }

    /// Re-initialises every filter and the identifier (estimate sequence numbers go on).
    pub fn restart(&mut self) {
        for slot in &mut self.slots {
            slot.filter.restart();
            slot.next_publish_ns = 0;
        }
        if let (Some(ident), Some(config)) = (self.identifier.as_mut(), &self.ident_config)
            && let Ok(fresh) = Identifier::new(&self.description, config.clone())
        {
            **ident = fresh;
        }
    }

    /// The vehicle.
    pub fn vehicle(&self) -> &Id {
        &self.vehicle
    }

    /// The vehicle description in use.
    pub fn description(&self) -> &Arc<VehicleDescription> {
        &self.description
    }

    /// The models, in configuration order.
    pub fn models(&self) -> Vec<ModelKind> {
        self.slots.iter().map(|s| s.kind).collect()
    }

    /// The id of model `index` (for keys).
    pub fn model_id(&self, index: usize) -> &Id {
        &self.slots[index].id
    }

    /// The neural filter, if this pipeline runs one.
    fn neural_filter(&mut self) -> Option<&mut NeuralFilter> {
        let slot = self
            .slots
            .iter_mut()
            .find(|s| s.kind == ModelKind::Neural)?;
        slot.filter.as_any_mut().downcast_mut::<NeuralFilter>()
    }

    /// What [`VehiclePipeline::handle`] will make the neural filter do with `msg`.
    pub(crate) fn neural_step(&mut self, msg: &Telemetry) -> NeuralStep {
        match self.neural_filter() {
            None => NeuralStep::Other,
            Some(f) if f.ignores(msg) => NeuralStep::Ignores,
            Some(f) => f
                .prediction_stamp(msg)
                .map_or(NeuralStep::Other, NeuralStep::PredictsTo),
        }
    }

    /// Feeds one telemetry message to every model and appends the estimates that became due
    /// (one per model and publication period of the measurement clock).
    pub fn handle(&mut self, msg: &Telemetry, out: &mut Vec<PipelineOutput>) {
        self.messages += 1;
        let stamp_ns = msg.stamp_ns();
        for (index, slot) in self.slots.iter_mut().enumerate() {
            slot.filter.apply(msg);
            if self.innovations {
                slot.filter.drain_innovations(&mut self.innovation_buf);
                for ev in self.innovation_buf.drain(..) {
                    out.push(PipelineOutput::Innovation {
                        model: index,
                        innovation: innovation_message(slot.id.as_str(), slot.innovation_seq, &ev),
                    });
                    slot.innovation_seq = slot.innovation_seq.wrapping_add(1);
                }
            }
            // A message the filter ignores leaves its clock, so no estimate can have come
            // due (each is published at the message that advanced the clock past its
            // time); said explicitly because a batched prediction may have advanced the
            // clock ahead of this message (`predict_neural_batch`).
            if !slot.filter.is_initialised() || slot.filter.ignores(msg) {
                continue;
            }
            let filter_ns = slot.filter.stamp_ns();
            // Late messages re-run history but do not advance the clock: no publication.
            if stamp_ns < filter_ns || filter_ns < slot.next_publish_ns {
                continue;
            }
            let estimate = Box::new(slot.filter.estimate(
                self.vehicle.as_str(),
                slot.id.as_str(),
                slot.seq,
                has_current(slot.kind),
            ));
            slot.seq = slot.seq.wrapping_add(1);
            slot.next_publish_ns = (filter_ns / self.period_ns + 1) * self.period_ns;
            out.push(PipelineOutput::Estimate {
                model: index,
                estimate,
                trigger_stamp_ns: stamp_ns,
            });
        }
        self.identify(msg, out);
    }

    /// Feeds the identifier (with the first dynamic filter's velocity, else the first
    /// initialised one's) and hands adopted coefficient sets to the Fossen filters.
    fn identify(&mut self, msg: &Telemetry, out: &mut Vec<PipelineOutput>) {
        let Some(ident) = self.identifier.as_mut() else {
            return;
        };
        let velocity = self
            .slots
            .iter()
            .filter(|s| {
                matches!(
                    s.kind,
                    ModelKind::Dynamic | ModelKind::DynamicCurrent | ModelKind::DynamicGm
                )
            })
            .chain(self.slots.iter())
            .find_map(|s| s.filter.body_velocity());
        ident.observe(msg, velocity);
        let stamp_ns = msg.stamp_ns();
        let Some(update) = ident.refit_if_due(stamp_ns) else {
            return;
        };
        let mut adopted = false;
        if update.adopted {
            for slot in &mut self.slots {
                match slot.filter.set_hydrodynamics(&update.hydrodynamics) {
                    Ok(changed) => adopted |= changed,
                    Err(e) => tracing::warn!(
                        vehicle = %self.vehicle,
                        model = %slot.kind,
                        "identified coefficients refused by the model: {e}"
                    ),
                }
            }
            if adopted {
                self.adopted_sets += 1;
            }
        }
        let mut coefficients = ident.report(stamp_ns);
        coefficients.adopted = adopted;
        out.push(PipelineOutput::Coefficients {
            coefficients,
            adopted,
        });
    }

    /// Coefficient sets handed to the dynamic filters so far.
    pub fn adopted_sets(&self) -> u64 {
        self.adopted_sets
    }

    /// The current estimate of every initialised model (for state queries).
    pub fn current_estimates(&self) -> Vec<Estimate> {
        self.slots
            .iter()
            .filter(|s| s.filter.is_initialised())
            .map(|s| {
                s.filter.estimate(
                    self.vehicle.as_str(),
                    s.id.as_str(),
                    s.seq,
                    has_current(s.kind),
                )
            })
            .collect()
    }

    /// Counters summed over the models.
    pub fn counters(&self) -> PipelineCounters {
        let screen = self.screen.counters();
        let mut c = PipelineCounters {
            messages: self.messages,
            rejected_stamp: screen.rejected_stamp,
            duplicates: screen.duplicates,
            clock_resets: screen.clock_resets,
            ..Default::default()
        };
        for slot in &self.slots {
            let k = slot.filter.counters();
            for kc in [&k.dvl, &k.yaw_rate, &k.heading, &k.depth, &k.position] {
                c.accepted += kc.accepted;
                c.gated += kc.gated;
                c.invalid += kc.invalid;
            }
            c.late_dropped += k.late_dropped;
            c.late_applied += k.late_applied;
            c.resets += k.resets;
        }
        c
    }

    /// The vehicle's `VehicleStatistics` (on `.../vehicles/<v>/stats`), stamped `stamp_ns`,
    /// with the latency quantiles of `latency`, live and in replay alike.
    pub fn statistics(
        &self,
        stamp_ns: u64,
        seq: u32,
        latency: &LatencyHistogram,
    ) -> VehicleStatistics {
        let c = self.counters();
        VehicleStatistics {
            header: MsgHeader::new(stamp_ns, seq),
            messages: c.messages,
            accepted: c.accepted,
            gated: c.gated,
            invalid: c.invalid,
            late_dropped: c.late_dropped,
            late_applied: c.late_applied,
            latency_p50_ms: latency.quantile_ms(0.5),
            latency_p99_ms: latency.quantile_ms(0.99),
            rejected_stamp: c.rejected_stamp,
            duplicates: c.duplicates,
            clock_resets: c.clock_resets,
        }
    }
}

/// The neural model's filter.
type NeuralFilter = Ekf<NeuralModel, { NeuralModel::N }>;

/// Work buffers of [`predict_neural_batch`], kept between calls (one per worker).
#[derive(Debug, Default)]
pub struct NeuralBatch {
    scratch: BatchScratch<{ NeuralModel::N }>,
}

/// What the next message does to a vehicle's neural filter.
pub(crate) enum NeuralStep {
    /// Nothing (an IMU sample it does not read, a DVL ping without bottom lock).
    Ignores,
    /// It integrates to this stamp first.
    PredictsTo(u64),
    /// Something else (an update or input without prediction, a late message, the first
    /// fix), or the pipeline has no neural model.
    Other,
}

/// Most messages handled after one batched neural prediction, live and in replay (replay
/// batches the same way so that it reproduces live). Batches form only from what is
/// already queued (a worker never waits to fill one). The cap bounds what the batch's
/// first messages wait for the others' predictions: at most 32, about 0.3 ms of the
/// default ensemble's batched evaluations (the last message waits about as long as it
/// would without the batch).
pub(crate) const NEURAL_BATCH_MAX: usize = 32;

/// Picks, in a run of messages about to be handled in order, the one of each vehicle whose
/// neural prediction can go in a batch: the vehicle's first message that its neural filter
/// does not ignore, if that message makes it predict. (The ignored messages before it do
/// not touch the filter, and [`VehiclePipeline::handle`] publishes nothing for a filter at a
/// message it ignores, so advancing the filter past them early changes no output.) `msgs`
/// gives each message's vehicle key and the message (`None`: not handled); `step` is
/// [`VehiclePipeline::neural_step`] on the vehicle's pipeline (`None`: not running).
/// Returns (key, index into `msgs`) per batched vehicle, for [`predict_neural_batch`].
pub(crate) fn neural_batch_candidates<'m, K: PartialEq + Clone>(
    msgs: impl IntoIterator<Item = (K, Option<&'m Telemetry>)>,
    mut step: impl FnMut(&K, usize, &Telemetry) -> Option<NeuralStep>,
) -> Vec<(K, usize)> {
    let mut decided: Vec<K> = Vec::new();
    let mut picked = Vec::new();
    for (i, (key, msg)) in msgs.into_iter().enumerate() {
        let Some(msg) = msg else {
            continue;
        };
        if decided.contains(&key) {
            continue;
        }
        match step(&key, i, msg) {
            Some(NeuralStep::Ignores) => {}
            Some(NeuralStep::PredictsTo(_)) => {
                picked.push((key.clone(), i));
                decided.push(key);
            }
            Some(NeuralStep::Other) | None => decided.push(key),
        }
    }
    picked
}

/// Advances the neural filters of several vehicles, each about to [`handle`] the message
/// paired with it (chosen by [`neural_batch_candidates`]; the messages before it in the
/// vehicle's run leave the filter alone), to that message's stamp in one batched
/// prediction: their filters share the network, so each weight block is loaded once per
/// group of vehicles instead of once per vehicle (`Ekf::predict_batch`). The `handle`
/// calls that follow then find their neural filter already there, and every state,
/// estimate and counter is bit for bit what `handle` alone gives (test
/// `neural_batches_change_nothing`). Returns the number of filters advanced.
///
/// [`handle`]: VehiclePipeline::handle
pub fn predict_neural_batch(
    batch: &mut [(&mut VehiclePipeline, &Telemetry)],
    buffers: &mut NeuralBatch,
) -> usize {
    let mut due: Vec<(&mut NeuralFilter, u64)> = batch
        .iter_mut()
        .filter_map(|(pipeline, msg)| {
            let stamp_ns = match pipeline.neural_step(msg) {
                NeuralStep::PredictsTo(stamp_ns) => stamp_ns,
                NeuralStep::Ignores | NeuralStep::Other => return None,
            };
            Some((pipeline.neural_filter()?, stamp_ns))
        })
        .collect();
    if due.len() < 2 {
        // Nothing to share: `handle` predicts it the usual way.
        return 0;
    }
    Ekf::predict_batch(&mut due, &mut buffers.scratch)
}

fn innovation_message(model: &str, seq: u32, ev: &InnovationEvent) -> Innovation {
    let kind = match ev.kind {
        MeasurementKind::Dvl => InnovationKind::Dvl,
        MeasurementKind::YawRate => InnovationKind::YawRate,
        MeasurementKind::Heading => InnovationKind::Heading,
        MeasurementKind::Depth => InnovationKind::Depth,
        MeasurementKind::Position => InnovationKind::Position,
    };
    Innovation {
        header: MsgHeader::new(ev.stamp_ns, seq),
        model: model.to_owned(),
        kind: kind.to_wire(),
        innovation: ev.innovation.innovation().to_vec(),
        innovation_covariance: ev.innovation.covariance().to_vec(),
        nis: ev.innovation.nis,
        gated: ev.gated,
    }
}

fn has_current(kind: ModelKind) -> bool {
    kind == ModelKind::DynamicCurrent
}

fn build_filter(
    kind: ModelKind,
    desc: &Arc<VehicleDescription>,
    config: &PipelineConfig,
) -> Result<Box<dyn VehicleFilter>, PipelineError> {
    let model_err = |source| PipelineError::Model {
        model: kind,
        source,
    };
    let imu = &desc.sensors.imu;
    let thrust = {
        let desc = desc.clone();
        move || -> shoal_estimator::ThrustFn {
            let desc = desc.clone();
            Box::new(move |cmds: &[f64]| generalized_thrust(&desc, cmds))
        }
    };
    let outliers = FixOutliers::from_acoustic(&desc.sensors.acoustic);
    let built: Box<dyn VehicleFilter> = match kind {
        ModelKind::Kinematic => finish(
            Ekf::new(
                KinematicBiasModel::new(imu, &config.kinematic).map_err(model_err)?,
                config.filter.clone(),
            )?,
            None,
            outliers,
        ),
        ModelKind::KinematicNobias => finish(
            Ekf::new(
                KinematicModel::new(imu, &config.kinematic).map_err(model_err)?,
                config.filter.clone(),
            )?,
            None,
            outliers,
        ),
        ModelKind::KinematicIns => finish(
            Ekf::new(
                InsModel::new(imu, &config.kinematic).map_err(model_err)?,
                config.filter.clone(),
            )?,
            None,
            outliers,
        ),
        ModelKind::Dynamic => finish(
            Ekf::new(
                DynamicModel::new(desc, &config.dynamic).map_err(model_err)?,
                config.filter.clone(),
            )?,
            Some(thrust()),
            outliers,
        ),
        ModelKind::DynamicCurrent => finish(
            Ekf::new(
                DynamicCurrentModel::new(desc, &config.dynamic).map_err(model_err)?,
                config.filter.clone(),
            )?,
            Some(thrust()),
            outliers,
        ),
        ModelKind::DynamicGm => finish(
            Ekf::new(
                DynamicGmModel::new(desc, &config.dynamic).map_err(model_err)?,
                config.filter.clone(),
            )?,
            Some(thrust()),
            outliers,
        ),
        ModelKind::Neural => {
            let mut network = config.neural.clone().ok_or(PipelineError::NoNetwork)?;
            network.set_imu(imu).map_err(model_err)?;
            finish(
                Ekf::new(network, config.filter.clone())?,
                Some(thrust()),
                outliers,
            )
        }
    };
    Ok(built)
}

/// A built filter with what every model gets: the fix outlier figures and, for the
/// thrust-driven models, the rotor-command-to-thrust map.
fn finish<M: ProcessModel<N> + 'static, const N: usize>(
    mut ekf: Ekf<M, N>,
    thrust: Option<shoal_estimator::ThrustFn>,
    outliers: Option<FixOutliers>,
) -> Box<dyn VehicleFilter> {
    if let Some(thrust) = thrust {
        ekf.set_thrust_fn(thrust);
    }
    ekf.set_fix_outliers(outliers);
    Box::new(ekf)
}

#[cfg(test)]
pub(crate) mod tests;
