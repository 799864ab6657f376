//! The configuration manager: each node's approved configuration is a profile file
//! (`DIR/node-NN.toml`, the format of `myohand profile export`, or `DIR/node-NN.dcf`, the
//! same as a CiA 306 DCF). When such a node boots, the NMT master holds it in
//! pre-operational and its identity and settings are checked against the file; a replaced
//! hand (another serial number) or a drifted setting gets the profile restored all or
//! nothing, stored (0x1010) and verified by reading back, and the file is updated
//! atomically with the new serial. Only then is the node started; a failure keeps it held.
//! Each outcome is an event (`config`) and a log line.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use crate::shell::{BlockingSdo, Gateway, GwEvent};
use myohand_master::od_client::{Sdo, Value};
use myohand_master::profile;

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
/// blocking thread). A restore needs the hands' access key; with none (the gateway never
/// falls back to the factory key) it fails, and says so.
pub fn check_and_restore(sdo: &mut dyn Sdo, path: &Path, node: u8, key: Option<u32>) -> anyhow::Result<Outcome> {
    let p = profile::load(path)?;
    let serial = match sdo.read(&myohand_od::by_name("identity.serial").expect("the identity entry"))? {
        Value::Int(v) => v as u32,
        Value::Text(_) => 0,
    };
    let changes = profile::plan(sdo, &p)?;
    if changes.is_empty() && serial == p.profile.serial {
        return Ok(Outcome::Verified);
    }
    let Some(key) = key else {
        anyhow::bail!(
            "{} settings differ from the approved profile (serial {serial}, the profile's {}), and the gateway has no access key to restore them: start it with --key-file or MYOHAND_KEY (it never uses the factory key)",
            changes.len(),
            p.profile.serial
        );
    };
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

/// How often the directory is read for profiles added or removed (a directory listing of a
/// few files: nothing to measure).
pub const RESCAN: std::time::Duration = std::time::Duration::from_millis(250);

/// The nodes with an approved configuration in `dir` (`node-NN.toml` or `node-NN.dcf`).
pub fn profiled_nodes(dir: &Path) -> Vec<u8> {
    let mut nodes: Vec<u8> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let n = name
                .strip_prefix("node-")?
                .strip_suffix(".toml")
                .or_else(|| name.strip_prefix("node-")?.strip_suffix(".dcf"))?;
            n.parse::<u8>().ok().filter(|n| (1..=127).contains(n))
        })
        .collect();
    nodes.sort_unstable();
    nodes.dedup();
    nodes
}

/// Runs the manager. Every node with an approved configuration in `dir` is held in
/// pre-operational at each boot (by the NMT master) until its check here passes: identity
/// and settings match, or the profile is restored, stored and read back. A failure keeps it
/// held, with an event. Checks come from the gateway's core on their own channel (none is
/// lost to a lagging subscriber); one runs per node at a time, and a reboot during a check
/// runs another for the new boot (the master ignores the earlier boot's outcome). The
/// directory is read again every [`RESCAN`] for profiles added or removed: a profile added
/// counts from the node's next boot after that. Returns once the
/// manager is registered with the gateway: every boot from then on is checked (and any since
/// the gateway started, for the nodes of `Options::verify`).
pub async fn spawn(
    gw: Gateway,
    dir: PathBuf,
    key: Option<u32>,
) -> Result<tokio::task::JoinHandle<()>, crate::shell::GatewayError> {
    let mut known = profiled_nodes(&dir);
    let mut checks = gw.verifier(&known).await?;
    Ok(tokio::spawn(async move {
        let (done_tx, mut done) = tokio::sync::mpsc::unbounded_channel::<u8>();
        let mut running: HashSet<u8> = HashSet::new();
        let mut waiting: std::collections::HashMap<u8, u32> = Default::default();
        let mut rescan = tokio::time::interval(RESCAN);
        let start = |node: u8, boot: u32| {
            let (gw, dir, done_tx) = (gw.clone(), dir.clone(), done_tx.clone());
            tokio::task::spawn_blocking(move || {
                run_check(&gw, &dir, node, boot, key);
                let _ = done_tx.send(node);
            });
        };
        loop {
            tokio::select! {
                c = checks.recv() => {
                    let Some((node, boot)) = c else { return };
                    if running.insert(node) {
                        start(node, boot);
                    } else {
                        waiting.insert(node, boot); // the latest boot of a node wins
                    }
                }
                Some(node) = done.recv() => {
                    running.remove(&node);
                    if let Some(boot) = waiting.remove(&node) {
                        running.insert(node);
                        start(node, boot);
                    }
                }
                _ = rescan.tick() => {
                    let now = profiled_nodes(&dir);
                    for &n in now.iter().filter(|n| !known.contains(n)) {
                        let _ = gw.require_verification(n, true).await;
                    }
                    for &n in known.iter().filter(|n| !now.contains(n)) {
                        tracing::warn!(node = n, "approved configuration removed: the node is no longer verified");
                        let _ = gw.require_verification(n, false).await;
                    }
                    known = now;
                }
            }
        }
    }))
}

/// One check of a node's boot, its outcome told to the master and published.
fn run_check(gw: &Gateway, dir: &Path, node: u8, boot: u32, key: Option<u32>) {
    let path = profile_path(dir, node);
    let mut sdo = BlockingSdo { gw: gw.clone(), node };
    let result = check_and_restore(&mut sdo, &path, node, key);
    let outcome = match &result {
        Ok(o) => {
            tracing::info!(node, boot, "configuration {o}");
            o.to_string()
        }
        Err(e) => {
            tracing::error!(node, boot, "configuration not restored, the node stays in pre-operational: {e:#}");
            format!("failed: {e:#}")
        }
    };
    let _ = gw.blocking_verified(node, boot, result.map(|_| ()).map_err(|e| format!("{e:#}")));
    gw.publish(GwEvent::Config { node, outcome });
}
