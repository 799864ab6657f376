//! `myohand-gateway`: the CANopen master of the modular prosthesis bus, on tokio.
//!
//! ```text
//! myohand-gateway --bus vcan0 [--listen 127.0.0.1:60000] [--http 127.0.0.1:8080] [--profiles DIR]
//! myohand-gateway --sim            # the built-in simulated bus and hand
//! ```
#![deny(unsafe_code)]

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context};
use clap::Parser;
use myohand_bus::canbus::AsyncSocketCan;
use myohand_bus::record::{Recorded, Recording, RotatingLog};
use myohand_gateway::auth::{Auth, Token};
use myohand_gateway::{cia309_server, config, http, shell};
use myohand_master::eds::Eds;

#[derive(Parser)]
#[command(name = "myohand-gateway", version, about = "The CANopen master of the modular prosthesis bus")]
struct Args {
    /// The SocketCAN interface (can0, vcan0); reopened when it goes down and comes back.
    #[arg(long, value_name = "IFACE", conflicts_with_all = ["sim", "slcan"], required_unless_present_any = ["sim", "slcan"])]
    bus: Option<String>,
    /// A USB-CAN adapter speaking SLCAN instead: its serial device (/dev/ttyACM0), a pty, or
    /// tcp:HOST:PORT; opened at --bitrate, reopened when it comes back.
    #[arg(long, value_name = "PORT", conflicts_with = "sim")]
    slcan: Option<String>,
    /// The SLCAN serial line's baud rate (a USB adapter ignores it).
    #[arg(long, default_value_t = 115_200)]
    slcan_baud: u32,
    /// The built-in simulated bus with a simulated hand on it.
    #[arg(long)]
    sim: bool,
    /// Node id of the simulated hand (--sim).
    #[arg(long, default_value_t = 16)]
    sim_node: u8,
    /// Serial number of the simulated hand (--sim).
    #[arg(long, default_value_t = 1)]
    sim_serial: u32,
    /// This master's node id (its heartbeat is 0x700 + id).
    #[arg(long, default_value_t = 1)]
    node_id: u8,
    /// Master heartbeat period (ms; 0: none).
    #[arg(long, default_value_t = 100)]
    heartbeat_ms: u16,
    /// Real-time priority (SCHED_FIFO, 1-99) of the bus core's thread (the master's heartbeat,
    /// the bus I/O and the CANopen services), as CANopenLinux's `canopend -p`: on a loaded
    /// board the clients' work then never delays a frame the hands watch. Needs root or
    /// CAP_SYS_NICE; without it the gateway says so and runs at the normal priority.
    #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(u8).range(1..=99))]
    rt_priority: Option<u8>,
    /// The bus's bit rate (bit/s), for the clients' share below.
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::value_parser!(u32).range(10_000..=1_000_000))]
    bitrate: u32,
    /// The share of the bus the clients' frames (SDO, LSS, raw) may take, percent: their
    /// identifiers win arbitration over the heartbeats, so a full bus would delay the ones
    /// the hands watch. Beyond it their frames wait (the default leaves half for the process
    /// data and the heartbeats).
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u8).range(1..=100))]
    client_bus_share: u8,
    /// Nodes that are myohands (PDOs decoded by the hand's dictionary).
    #[arg(long = "hand", value_name = "NODE", default_values_t = [16u8])]
    hands: Vec<u8>,
    /// EDS of another node, for its PDOs: NODE=FILE (repeatable).
    #[arg(long, value_name = "NODE=FILE")]
    eds: Vec<String>,
    /// CiA 309-3 ASCII gateway (cocomm) on TCP.
    #[arg(long, default_value = "127.0.0.1:60000")]
    listen: SocketAddr,
    /// CiA 309-3 on a Unix socket too.
    #[arg(long, value_name = "PATH")]
    unix: Option<PathBuf>,
    /// JSON API, event stream and the fitting page over HTTP; the browser signs in by the
    /// one-time link printed at start.
    #[arg(long, value_name = "ADDR")]
    http: Option<SocketAddr>,
    /// A host name the HTTP listener answers for, beside its IP addresses and `localhost`
    /// (repeatable): any other `Host` is refused (DNS rebinding).
    #[arg(long, value_name = "NAME")]
    allow_host: Vec<String>,
    /// Token required of every TCP client, loopback included (at least 8 characters, no
    /// spaces); or MYOHAND_GATEWAY_TOKEN. Prefer --token-file: a token in the arguments shows
    /// in the process list. With none, the gateway makes one at each start (128 random bits)
    /// and writes it where only this user can read it (`myohand --gateway` finds it there):
    /// $MYOHAND_STATE_DIR, $XDG_RUNTIME_DIR/myohand or ~/.local/state/myohand, as
    /// gateway-PORT.token.
    #[arg(long, env = "MYOHAND_GATEWAY_TOKEN", hide_env_values = true, conflicts_with = "token_file")]
    token: Option<String>,
    /// 309-3 sessions at once, per listener (one more is told so and closed); HTTP
    /// connections at once.
    #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u16).range(1..=4096))]
    max_connections: u16,
    /// A 309-3 session with no request for this long is closed (s).
    #[arg(long, default_value_t = 300, value_parser = clap::value_parser!(u64).range(1..=86_400))]
    idle_timeout_s: u64,
    /// A 309-3 session that must authenticate and has not within this long is closed (s).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=600))]
    auth_timeout_s: u64,
    /// The token from a file (its first line).
    #[arg(long, value_name = "FILE")]
    token_file: Option<PathBuf>,
    /// The Unix socket's group (a name or a number): its members may use the gateway. The
    /// socket is created with mode 0660.
    #[arg(long, value_name = "GROUP", requires = "unix")]
    unix_group: Option<String>,
    /// Approved configurations: DIR/node-NN.toml (or .dcf). Such a node is held in
    /// pre-operational at each boot until it matches, or is restored, stored and read back.
    #[arg(long, value_name = "DIR")]
    profiles: Option<PathBuf>,
    /// The hands' access key for restores and the fitting page's locked writes (a file with
    /// the key); or MYOHAND_KEY. Never the factory key by default: without it, restores and
    /// locked writes are refused (with --sim, the simulated hand gets this key, or one of
    /// the run's own that only the gateway knows).
    #[arg(long, value_name = "FILE")]
    key_file: Option<PathBuf>,
    /// Record the bus (candump -l format), rotated by size.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    #[arg(long, default_value_t = 16)]
    record_max_mb: u64,
    #[arg(long, default_value_t = 5)]
    record_keep: usize,
    /// The structured event log: one JSON object per line (node up/down, state changes,
    /// EMCY, bus conditions, configuration outcomes; PDOs are in the recording).
    #[arg(long, value_name = "FILE")]
    event_log: Option<PathBuf>,
    /// Default SDO timeout (ms).
    #[arg(long, default_value_t = 1000)]
    sdo_timeout_ms: u64,
    /// Stop after this many seconds (0: run until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    seconds: u64,
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "myohand_gateway=info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let args = Args::parse();
    // One thread: the gateway is I/O bound, and tasks that hand work to each other on one
    // thread wake each other without crossing cores (the SDO path is several hops).
    let rt = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("myohand-gateway: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    match rt.block_on(run(args)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("myohand-gateway: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Appends every event but PDOs to `file` as JSON lines with the wall-clock time.
async fn event_log(mut rx: tokio::sync::broadcast::Receiver<Arc<shell::GwEvent>>, file: std::fs::File) {
    use std::io::Write;
    let mut out = std::io::LineWriter::new(file);
    loop {
        let line = match rx.recv().await {
            Ok(e) if matches!(*e, shell::GwEvent::Pdo { .. }) => continue,
            Ok(e) => {
                let t = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_secs_f64())
                    .unwrap_or(0.0);
                let mut v = serde_json::to_value(&*e).unwrap_or_default();
                v["time"] = serde_json::json!(t);
                v.to_string()
            }
            Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                format!("{{\"event\":\"lagged\",\"missed\":{n}}}")
            }
            Err(_) => return,
        };
        if writeln!(out, "{line}").is_err() {
            tracing::error!("the event log cannot be written; it stops");
            return;
        }
    }
}

/// The access control from --token, --token-file or the environment: a token that is empty
/// or too weak is refused at start, never taken as "no token". With none of them, a token of
/// this start's own, written to the user's token file for the 309-3 `port`.
fn auth(args: &Args, port: u16) -> anyhow::Result<Auth> {
    let text = match (&args.token, &args.token_file) {
        (Some(t), _) => Some(t.clone()),
        (None, Some(f)) => Some(
            std::fs::read_to_string(f)
                .with_context(|| format!("cannot read the token file {}", f.display()))?
                .lines()
                .next()
                .unwrap_or("")
                .to_string(),
        ),
        (None, None) => None,
    };
    let token = match text {
        Some(t) => Token::new(&t).context("--token")?,
        None => {
            let (t, path) = myohand_master::token_file::create(port)?;
            tracing::info!("the clients' token is in {} (only this user can read it)", path.display());
            Token::new(&t).expect("32 hex digits")
        }
    };
    Ok(Auth::with_token(token))
}

/// Listens on a Unix socket: a stale socket at the path is replaced, anything else there is
/// an error (never removed); the socket gets mode 0660 and the group asked for.
fn unix_listener(path: &std::path::Path, group: Option<&str>) -> anyhow::Result<tokio::net::UnixListener> {
    use std::os::unix::fs::{FileTypeExt, PermissionsExt};
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_socket() => {
            std::fs::remove_file(path).with_context(|| format!("cannot replace the socket {}", path.display()))?
        }
        Ok(_) => bail!("{} exists and is not a socket: not removed; give another --unix path", path.display()),
        Err(_) => {}
    }
    let l = tokio::net::UnixListener::bind(path).with_context(|| format!("cannot listen on {}", path.display()))?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o660))
        .with_context(|| format!("cannot set the mode of {}", path.display()))?;
    if let Some(g) = group {
        let gid = match g.parse::<u32>() {
            Ok(n) => n,
            Err(_) => nix::unistd::Group::from_name(g)
                .with_context(|| format!("cannot look up the group {g}"))?
                .with_context(|| format!("no group named {g}"))?
                .gid
                .as_raw(),
        };
        std::os::unix::fs::chown(path, None, Some(gid))
            .with_context(|| format!("cannot give {} to the group {g}", path.display()))?;
    }
    Ok(l)
}

/// Removes the Unix socket at the end, if it is still a socket.
fn remove_socket(path: &std::path::Path) {
    use std::os::unix::fs::FileTypeExt;
    if std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_socket()) {
        let _ = std::fs::remove_file(path);
    }
}

async fn run(args: Args) -> anyhow::Result<()> {
    // The 309-3 port first: the token file is named after it.
    let tcp = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    let auth = Arc::new(auth(&args, tcp.local_addr()?.port())?);
    let mut eds = Vec::new();
    for spec in &args.eds {
        let (node, file) = spec.split_once('=').context("--eds takes NODE=FILE")?;
        let node: u8 = node.parse().ok().filter(|n| (1..=127).contains(n)).context("--eds: the node is 1-127")?;
        let text = std::fs::read_to_string(file).with_context(|| format!("cannot read {file}"))?;
        eds.push((node, Eds::parse(&text).with_context(|| file.to_string())?));
    }
    let mut key = myohand_master::od_client::given_key(args.key_file.as_deref())?;
    if args.sim && key.is_none() {
        // The simulated hand's key is this run's own: the published factory key opens nothing.
        let mut b = [0u8; 4];
        getrandom::fill(&mut b).map_err(|e| anyhow::anyhow!("the random source failed: {e}"))?;
        key = Some(u32::from_le_bytes(b).max(1));
    }
    let recording = match &args.record {
        Some(p) => Recording::file(
            RotatingLog::create(
                p,
                args.bus.as_deref().unwrap_or("vcan0"),
                args.record_max_mb * 1_000_000,
                args.record_keep,
            )
            .with_context(|| format!("cannot record to {}", p.display()))?,
        ),
        None => Recording::none(),
    };
    let opts = shell::Options {
        node_id: args.node_id,
        heartbeat_ms: args.heartbeat_ms,
        rt_priority: args.rt_priority,
        bitrate: args.bitrate,
        client_bus_share: args.client_bus_share as f64 / 100.0,
        hands: args.hands.clone(),
        eds,
        sdo_timeout_ms: args.sdo_timeout_ms,
        // Held from the first frame: no boot is started unverified before the manager runs.
        verify: args.profiles.as_deref().map(config::profiled_nodes).unwrap_or_default(),
        ..shell::Options::default()
    };
    let mut sim_thread = None;
    let gw = if args.sim {
        let (gw, t) = spawn_simulated(&args, opts, recording.clone(), key)?;
        sim_thread = Some(t);
        gw
    } else if let Some(spec) = args.slcan.clone() {
        use myohand_bus::slcan::{AsyncSlcan, Port};
        let port = Port::parse(&spec, args.slcan_baud);
        let bitrate = args.bitrate;
        // Fail early with the reason when the adapter is not there at start.
        drop(AsyncSlcan::open(port.clone(), bitrate).with_context(|| format!("cannot open the SLCAN adapter {spec}"))?);
        let rec = recording.clone();
        shell::Gateway::spawn(opts, move || {
            AsyncSlcan::open(port.clone(), bitrate).map(|b| Recorded::new(b, rec.clone()))
        })
    } else {
        let iface = args.bus.clone().expect("clap requires --bus, --slcan or --sim");
        // Fail early with a hint when the interface does not exist at start.
        drop(AsyncSocketCan::open(&iface).with_context(|| {
            format!("cannot open SocketCAN {iface} (is it up? on a machine without CAN: tools/vcan-vm -- myohand-gateway ...)")
        })?);
        let rec = recording.clone();
        shell::Gateway::spawn(opts, move || AsyncSocketCan::open(&iface).map(|b| Recorded::new(b, rec.clone())))
    };

    tracing::info!("CiA 309-3 gateway on {}", tcp.local_addr()?);
    let limits = cia309_server::Limits {
        max_connections: args.max_connections as usize,
        idle_timeout: std::time::Duration::from_secs(args.idle_timeout_s),
        auth_timeout: std::time::Duration::from_secs(args.auth_timeout_s),
    };
    tokio::spawn(cia309_server::serve_tcp(gw.clone(), tcp, auth.clone(), limits));
    if let Some(path) = &args.unix {
        let l = unix_listener(path, args.unix_group.as_deref())?;
        tracing::info!("CiA 309-3 gateway on {}", path.display());
        tokio::spawn(cia309_server::serve_unix(gw.clone(), l, limits));
    }
    if let Some(addr) = args.http {
        let l = tokio::net::TcpListener::bind(addr).await.with_context(|| format!("cannot listen on {addr}"))?;
        let local = l.local_addr()?;
        tracing::info!("HTTP API on http://{local}");
        let app_config = myohand_gateway::app::Config { key, profiles: args.profiles.clone() };
        let extra = myohand_gateway::app::api(gw.clone(), args.hands.clone(), app_config)
            .merge(sim_routes(sim_thread.as_ref()));
        let policy = http::Policy::for_port(local.port(), args.allow_host.clone());
        let app = http::router_with_policy(gw.clone(), auth.clone(), args.hands.clone(), extra, policy);
        // The one-time sign-in link (as Jupyter's): it sets the browser's session cookie, and
        // no token stays in the address bar or the history.
        let shown = if local.ip().is_unspecified() { SocketAddr::from(([127, 0, 0, 1], local.port())) } else { local };
        let once = auth.issue_login_link(std::time::Instant::now()).context("no sign-in link could be made")?;
        tracing::info!(
            "the fitting page on http://{shown}/ : sign in by opening http://{shown}/login?once={once} (once)"
        );
        let max = args.max_connections as usize;
        tokio::spawn(async move { http::serve_capped(l, app, max).await });
    }
    if let Some(path) = &args.event_log {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("cannot write {}", path.display()))?;
        tokio::spawn(event_log(gw.subscribe(), file));
    }
    if let Some(dir) = &args.profiles {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        config::spawn(gw.clone(), dir.clone(), key).await?;
        tracing::info!("approved configurations in {}", dir.display());
    }

    if args.seconds > 0 {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = tokio::time::sleep(std::time::Duration::from_secs(args.seconds)) => {}
        }
    } else {
        tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
    }
    tracing::info!("stopping");
    if let Some(hand) = sim_thread {
        stop_simulated(hand);
    }
    recording.flush()?;
    if let Some(path) = &args.unix {
        remove_socket(path);
    }
    Ok(())
}

/// The simulated hand (`--sim`), served in a thread of its own.
#[cfg(feature = "sim")]
type SimThread = (myohand_sim::serve::Background, myohand_sim::patient::Remote);
#[cfg(not(feature = "sim"))]
type SimThread = ();

/// The sim-only routes (the simulated patient), with `--sim`.
#[cfg(feature = "sim")]
fn sim_routes(hand: Option<&SimThread>) -> axum::Router {
    hand.map_or_else(axum::Router::new, |(_, patient)| myohand_gateway::sim_api::routes(patient.clone()))
}
#[cfg(not(feature = "sim"))]
fn sim_routes(_: Option<&SimThread>) -> axum::Router {
    axum::Router::new()
}

#[cfg(feature = "sim")]
fn stop_simulated((hand, _): SimThread) {
    if let Err(e) = hand.stop() {
        tracing::error!("the simulated hand stopped: {e}");
    }
}
#[cfg(not(feature = "sim"))]
fn stop_simulated(_: SimThread) {}

/// `--sim`: the gateway on an in-process bus with a simulated hand on it, in a thread of its
/// own until stopped.
#[cfg(feature = "sim")]
fn spawn_simulated(
    args: &Args,
    opts: shell::Options,
    recording: Recording,
    key: Option<u32>,
) -> anyhow::Result<(shell::Gateway, SimThread)> {
    use myohand_bus::canbus::Hub;
    let hub = Hub::new(1_000_000);
    let gw_port = hub.async_port();
    // A simulated patient on the EMG inputs, at rest, driven by the sim-only endpoint.
    let patient = myohand_sim::patient::Remote::default();
    let thread = myohand_sim::serve::Background::on_bus(
        myohand_sim::serve::Options {
            patient: Some(patient.clone()),
            access_key: key,
            ..myohand_sim::serve::Options::hand(args.sim_node, args.sim_serial)
        },
        hub.port(),
    );
    tracing::info!("simulated hand node {} (serial {}) on the in-process bus", args.sim_node, args.sim_serial);
    // The gateway's endpoint exists before the hand starts, so its boot-up is seen.
    let mut first = Some(gw_port);
    let gw = shell::Gateway::spawn(opts, move || {
        Ok(Recorded::new(first.take().unwrap_or_else(|| hub.async_port()), recording.clone()))
    });
    Ok((gw, (thread, patient)))
}

/// A daemon built for a socket board, without the simulator (`--no-default-features`).
#[cfg(not(feature = "sim"))]
fn spawn_simulated(
    _: &Args,
    _: shell::Options,
    _: Recording,
    _: Option<u32>,
) -> anyhow::Result<(shell::Gateway, SimThread)> {
    bail!("this myohand-gateway is built without the simulator (cargo feature `sim`): give --bus IFACE")
}
