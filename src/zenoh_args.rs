//! Zenoh session options shared by the networked commands.

use anyhow::{Context, Result, anyhow};

/// How to join the Zenoh network.
#[derive(clap::Args, Debug, Clone)]
pub struct ZenohArgs {
    /// Zenoh mode: peer (default) or client (through a router).
    #[arg(long, default_value = "peer", value_parser = ["peer", "client"])]
    pub mode: String,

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
    /// The Zenoh configuration these options describe.
    pub fn config(&self) -> Result<zenoh::Config> {
        let mut config = zenoh::Config::default();
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow!("zenoh config {key} = {value}: {e}"))
        };
        set(&mut config, "mode", format!("{:?}", self.mode))?;
        if !self.connect.is_empty() {
            set(
                &mut config,
                "connect/endpoints",
                serde_json::to_string(&self.connect)?,
            )?;
        }
        if !self.listen.is_empty() {
            set(
                &mut config,
                "listen/endpoints",
                serde_json::to_string(&self.listen)?,
            )?;
        }
        if self.no_multicast {
            set(&mut config, "scouting/multicast/enabled", "false".into())?;
        }
        Ok(config)
    }

    /// Opens a session.
    pub async fn open(&self) -> Result<zenoh::Session> {
        zenoh::open(self.config()?)
            .await
            .map_err(|e| anyhow!("{e}"))
            .context("opening the Zenoh session")
    }
}
