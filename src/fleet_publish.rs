//! Publishing a simulated fleet's events over Zenoh (`shoal agents`, `shoal demo`): one
//! publisher per vehicle and key on a declared key expression, `Block` congestion control
//! (Zenoh's default for puts is `Drop`; telemetry must not be lost).

use anyhow::{Result, anyhow};
use shoal_agents::{Emitted, FleetSim, SimEvent};
use shoal_protocol::{Id, TelemetryKind, encode, encode_into, keys};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;

/// Publishers of every vehicle of a [`FleetSim`].
pub struct FleetPublishers {
    telemetry: Vec<Vec<Publisher<'static>>>,
    truth: Vec<Publisher<'static>>,
    reference: Vec<Publisher<'static>>,
    references: Vec<(usize, Vec<u8>)>,
    buf: Vec<u8>,
    /// Telemetry messages published.
    pub telemetry_published: u64,
    /// Truth messages published.
    pub truth_published: u64,
}

impl FleetPublishers {
    /// Declares the publishers of every vehicle of `sim` in `fleet`.
    pub async fn declare(session: &zenoh::Session, fleet: &Id, sim: &FleetSim) -> Result<Self> {
        let declare = |key: String| {
            let session = session.clone();
            async move {
                // A declared key expression travels as a numeric id and lets every
                // receiver cache its route; with a plain string key, Zenoh matches the
                // key against its whole resource tree on every message (docs/protocol.md).
                let declared = session
                    .declare_keyexpr(key.clone())
                    .await
                    .map_err(|e| anyhow!("declaring key expression {key}: {e}"))?;
                session
                    .declare_publisher(declared)
                    .congestion_control(CongestionControl::Block)
                    .await
                    .map_err(|e| anyhow!("declaring publisher {key}: {e}"))
            }
        };
        let ids = sim.ids();
        let mut telemetry = Vec::with_capacity(ids.len());
        let mut truth = Vec::with_capacity(ids.len());
        let mut reference = Vec::with_capacity(ids.len());
        for id in ids {
            let mut per_kind = Vec::with_capacity(TelemetryKind::ALL.len());
            for kind in TelemetryKind::ALL {
                per_kind.push(declare(keys::telemetry(fleet, id, kind)).await?);
            }
            telemetry.push(per_kind);
            truth.push(declare(keys::truth(fleet, id)).await?);
            reference.push(declare(keys::reference(fleet, id)).await?);
        }
        let references = sim
            .reference_paths()
            .map(|(i, p)| Ok((i, encode(p)?)))
            .collect::<Result<_>>()?;
        Ok(Self {
            telemetry,
            truth,
            reference,
            references,
            buf: Vec::with_capacity(256),
            telemetry_published: 0,
            truth_published: 0,
        })
    }

    /// Publishes every vehicle's reference path (again, for late subscribers).
    pub async fn publish_references(&self) -> Result<()> {
        for (i, bytes) in &self.references {
            self.reference[*i]
                .put(bytes.clone())
                .await
                .map_err(crate::zenoh_args::zenoh_error)?;
        }
        Ok(())
    }

    /// Publishes one event; truth only when `with_truth`.
    pub async fn publish(&mut self, e: &Emitted, with_truth: bool) -> Result<()> {
        match &e.event {
            SimEvent::Telemetry(msg) => {
                msg.encode_into(&mut self.buf)?;
                self.telemetry[e.vehicle][msg.kind().index()]
                    .put(self.buf.clone())
                    .await
                    .map_err(crate::zenoh_args::zenoh_error)?;
                self.telemetry_published += 1;
            }
            SimEvent::Truth(t) if with_truth => {
                encode_into(t, &mut self.buf)?;
                self.truth[e.vehicle]
                    .put(self.buf.clone())
                    .await
                    .map_err(crate::zenoh_args::zenoh_error)?;
                self.truth_published += 1;
            }
            SimEvent::Truth(_) => {}
        }
        Ok(())
    }
}
