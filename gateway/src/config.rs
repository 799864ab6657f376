//! The configuration manager: each node's approved configuration is a profile file
//! (`DIR/node-NN.toml`, the format of `myohand profile export`, or `DIR/node-NN.dcf`, the
//! same as a CiA 306 DCF). When a node comes up or
//! reboots, its identity and settings are checked against it; a replaced hand (another
//! serial number) or a drifted setting gets the profile restored all or nothing, stored
//! (0x1010) and verified by reading back, and the file is updated atomically with the new
//! serial. Each outcome is an event (`config`) and a log line.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use crate::access::{Sdo, Value};
use crate::profile;
use crate::shell::{BlockingSdo, Gateway, GwEvent};

/// The profile file of a node: its DCF if there is one, else its TOML profile.
pub fn profile_path(dir: &Path, node: u8) -> PathBuf {
    let dcf = dir.join(format!("node-{node}.dcf"));
    if dcf.exists() {
        return dcf;
    }
    dir.join(format!("node-{node}.toml"))
}

/// What a check found and did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Identity and every setting match the approved profile.
    Verified,
    /// Settings were restored (and stored, and read back).
    Restored { changed: usize, serial: u32, was: u32 },
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Outcome::Verified => write!(f, "verified: the node matches its approved profile"),
            Outcome::Restored { changed, serial, was } if serial != was => write!(
                f,
                "restored: replacement node (serial {serial}, the profile was for {was}); {changed} settings written, stored and verified"
            ),
            Outcome::Restored { changed, .. } => write!(f, "restored: {changed} settings had drifted; written, stored and verified"),
        }
    }
}

/// Checks one node against its profile and restores it if needed (blocking: run it in a
/// blocking thread).
pub fn check_and_restore(sdo: &mut dyn Sdo, path: &Path, node: u8, key: u32) -> anyhow::Result<Outcome> {
    let p = profile::load(path)?;
    let serial = match sdo.read(&myohand_od::by_name("identity.serial").expect("the identity entry"))? {
        Value::Int(v) => v as u32,
        Value::Text(_) => 0,
    };
    let changes = profile::plan(sdo, &p)?;
    if changes.is_empty() && serial == p.profile.serial {
        return Ok(Outcome::Verified);
    }
    profile::apply(sdo, &changes, key)?;
    let was = p.profile.serial;
    if serial != was {
        let mut updated = p;
        updated.profile.serial = serial;
        let title = format!("myohand approved configuration, kept by myohand-gateway (restored to serial {serial})");
        profile::save(path, &updated, node, &title)?;
    }
    Ok(Outcome::Restored { changed: changes.len(), serial, was })
}

/// Runs the manager: checks every node that comes up or reboots and has a profile in `dir`.
pub fn spawn(gw: Gateway, dir: PathBuf, key: u32) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let mut rx = gw.subscribe();
        let busy: Arc<Mutex<HashSet<u8>>> = Arc::default();
        loop {
            let node = match rx.recv().await {
                Ok(e) => match *e {
                    GwEvent::NodeUp { node } | GwEvent::Rebooted { node } => node,
                    _ => continue,
                },
                Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => continue,
                Err(_) => return,
            };
            let path = profile_path(&dir, node);
            if !path.exists() || !busy.lock().expect("busy set").insert(node) {
                continue;
            }
            let (gw2, busy2) = (gw.clone(), busy.clone());
            tokio::task::spawn_blocking(move || {
                // Let the node finish booting (it is started by the NMT master meanwhile).
                std::thread::sleep(std::time::Duration::from_millis(50));
                let mut sdo = BlockingSdo { gw: gw2.clone(), node };
                let outcome = match check_and_restore(&mut sdo, &path, node, key) {
                    Ok(o) => {
                        tracing::info!(node, "configuration {o}");
                        o.to_string()
                    }
                    Err(e) => {
                        tracing::error!(node, "configuration not restored: {e:#}");
                        format!("failed: {e:#}")
                    }
                };
                gw2.publish(GwEvent::Config { node, outcome });
                busy2.lock().expect("busy set").remove(&node);
            });
        }
    })
}
