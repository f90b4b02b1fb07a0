//! Zenoh session options shared by the networked commands; they map onto
//! [`shoal_service::ZenohSettings`], the `[zenoh]` table of the estimator's config file.

use anyhow::{Context, Result, anyhow};
use shoal_service::{ZenohMode, ZenohSettings};

/// How to join the Zenoh network.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// Zenoh mode: peer (the default) or client (through a router).
    #[arg(long)]
    pub mode: Option<ZenohMode>,

    /// Endpoints to connect to, e.g. tcp/127.0.0.1:7447 (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub connect: Vec<String>,

    /// Endpoints to listen on, e.g. tcp/0.0.0.0:7447 (comma separated).
    #[arg(long, value_delimiter = ',')]
    pub listen: Vec<String>,

    /// Disable multicast scouting (peer discovery on the LAN); use with --connect/--listen.
    #[arg(long)]
    pub no_multicast: bool,
}

impl ZenohArgs {
    /// Overrides `settings` with the options given.
    pub fn apply(&self, settings: &mut ZenohSettings) {
        if let Some(mode) = self.mode {
            settings.mode = mode;
        }
        if !self.connect.is_empty() {
            settings.connect = self.connect.clone();
        }
        if !self.listen.is_empty() {
            settings.listen = self.listen.clone();
        }
        if self.no_multicast {
            settings.multicast_scouting = false;
        }
    }

    /// The settings these options describe on top of the defaults.
    pub fn settings(&self) -> ZenohSettings {
        let mut s = ZenohSettings::default();
        self.apply(&mut s);
        s
    }

    /// Opens a session.
    pub async fn open(&self) -> Result<zenoh::Session> {
        let config = self.settings().zenoh_config()?;
        zenoh::open(config)
            .await
            .map_err(crate::zenoh_args::zenoh_error)
            .context("opening the Zenoh session")
    }
}

/// A Zenoh error as one readable line (no source locations, no debug structs).
pub fn zenoh_error(e: zenoh::Error) -> anyhow::Error {
    anyhow!(shoal_service::readable_zenoh_error(&e.to_string()))
}
