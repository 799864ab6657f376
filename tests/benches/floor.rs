//! The gateway and the simulated hand at their floors, natively (issue 13, items 1 and 2).
//!
//! The goals are set in the VM's vcan run (`tools/bench-vcan`), where TCG's software
//! emulation costs every switch between processes or threads hundreds of microseconds and the
//! guest's timers fire a millisecond or more late even for a process that does nothing but
//! wait (the bare node misses the TPDO goal there too). This machine's kernel has no CAN and
//! its KVM does not boot a guest, so this is the substitute measure, on the real CPU: the same
//! processes' code (the gateway's core and 309-3 servers as the daemon runs them, the
//! simulated hand's `run_on_bus` loop, the firmware's bare node), with the in-process hub (1
//! Mbit/s, wire times accounted) in the place of vcan0 on **both** sides of every ratio. It is
//! fair for the ratios: the floor and ours cross the same bus model, so the bus cancels out,
//! and what is left is ours against the least any implementation must pay.
//!
//! In one run, interleaved so both sides see the same machine:
//! - the floor of a gateway: a line echoed by a do-nothing process (blocking reads, no
//!   runtime, no parsing) over TCP and over a Unix socket, plus the direct SDO read of the
//!   same node on the same bus (the stack's SDO client on a bus endpoint of its own);
//! - ours: the same read as a 309-3 request through the gateway (core on its own thread, the
//!   clients' servers on a one-thread runtime, as `myohand-gateway` runs), over TCP and Unix;
//! - beside the floor, the same echo through a do-nothing core on a thread of its own (the
//!   two crossings that issue 14's isolation of the bus core costs any gateway built so):
//!   what of ours is left above that is our own code's;
//! - the simulated hand (plant and all) against the bare node: the SDO round trip and the
//!   TPDO1 event timer's (20 ms) deviation, from the hub's stamps (the sender's send time,
//!   as SO_TIMESTAMP gives on vcan).
//!
//! `cargo bench -p myohand-tests --bench floor`

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use myohand_bus::canbus::{CanBus, Hub, Port};
use myohand_gateway::auth::{Auth, Token};
use myohand_gateway::cia309_server;
use myohand_gateway::shell::{Gateway, Options};
use myohand_od::pdo::tpdo_cob_id;
use myohand_tests::{echo, SdoReader};

/// The clients' token: every TCP listener asks for one.
const TOKEN: &str = "bench-token-1";
const READS: usize = 2000;
/// Between rounds of reads: each round asks the gateway twice (2 of its clients' frames).
const PACE: Duration = Duration::from_millis(2);
/// Each of the two TPDO phases: the nodes at the normal priority, then under SCHED_FIFO.
const TIMER_S: u64 = 10;
const SIM: u8 = 16;
const BARE: u8 = 18;
const SERIAL: u32 = 4242;

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((p / 100.0 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

/// A TPDO1 seen on the bus: identifier, the hub's stamp (us), data, length, and whether the
/// nodes ran under SCHED_FIFO then.
type Stamp = (u16, u64, [u8; 8], usize, bool);

/// A child process killed when dropped.
struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A blocking line client: one request, one answer line, timed.
struct Lines<S: Read + Write> {
    r: BufReader<S>,
    seq: u32,
    line: String,
}

impl<S: Read + Write> Lines<S> {
    fn new(s: S) -> Self {
        Lines { r: BufReader::new(s), seq: 0, line: String::new() }
    }

    /// `[seq] body`; the answer must be `[seq] expect`.
    fn ask(&mut self, body: &str, expect: &str) -> f64 {
        self.seq += 1;
        let q = format!("[{}] {body}\n", self.seq);
        self.line.clear();
        let t = Instant::now();
        self.r.get_mut().write_all(q.as_bytes()).unwrap();
        self.r.read_line(&mut self.line).unwrap();
        let us = t.elapsed().as_secs_f64() * 1e6;
        assert_eq!(self.line.trim_end(), format!("[{}] {expect}", self.seq), "`{body}`");
        us
    }
}

fn connect<S>(f: impl Fn() -> std::io::Result<S>) -> S {
    let t = Instant::now();
    loop {
        if let Ok(s) = f() {
            return s;
        }
        assert!(t.elapsed() < Duration::from_secs(10), "nothing listens");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn us(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

fn realtime(priority: u8) {
    if let Err(e) = myohand_gateway::shell::set_realtime(priority) {
        eprintln!("(SCHED_FIFO refused: {e}; figures under contention)");
    }
}

fn row(label: &str, ours: &mut [f64], floor: &mut [f64]) -> f64 {
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (om, fm) = (mean(ours), mean(floor));
    let (o50, o90, o99) = (pct(ours, 50.0), pct(ours, 90.0), pct(ours, 99.0));
    let (f50, f90, f99) = (pct(floor, 50.0), pct(floor, 90.0), pct(floor, 99.0));
    println!(
        "| {label} | {o50:.0} / {o90:.0} / {o99:.0} ({om:.0}) | {f50:.0} / {f90:.0} / {f99:.0} ({fm:.0}) | {:.2}x ({:.2}x) |",
        o50 / f50,
        om / fm
    );
    o50 / f50
}

/// The floor of a gateway whose bus core has a thread of its own (issue 14), over TCP: a line
/// read on a one-thread runtime, handed to a do-nothing "core" on another thread's runtime
/// (tokio's mpsc) and answered back (a oneshot), then echoed: the two thread crossings that
/// the isolation costs, with no parsing and no CANopen. Not the floor (that is the
/// plain echo); what of ours is left above it is our own code's.
fn hop_echo(addr: &'static str, stop: Arc<tokio::sync::Notify>) -> std::thread::JoinHandle<()> {
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt};
    let (tx, mut rx) = tokio::sync::mpsc::channel::<tokio::sync::oneshot::Sender<()>>(64);
    let core_stop = stop.clone();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(async move {
            tokio::select! {
                _ = async { while let Some(r) = rx.recv().await { let _ = r.send(()); } } => {}
                _ = core_stop.notified() => {}
            }
        })
    });
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        rt.block_on(async move {
            let l = tokio::net::TcpListener::bind(addr).await.unwrap();
            let serve = async {
                let (s, _) = l.accept().await.unwrap();
                s.set_nodelay(true).unwrap();
                let (r, mut w) = s.into_split();
                let mut lines = tokio::io::BufReader::new(r).lines();
                while let Ok(Some(line)) = lines.next_line().await {
                    let (otx, orx) = tokio::sync::oneshot::channel();
                    tx.send(otx).await.unwrap();
                    orx.await.unwrap();
                    w.write_all(format!("{line}\n").as_bytes()).await.unwrap();
                }
            };
            tokio::select! {
                _ = serve => {}
                _ = stop.notified() => {}
            }
        })
    })
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("echo-tcp") => return echo(std::net::TcpListener::bind(&args[2]).unwrap().accept().unwrap().0),
        Some("echo-unix") => {
            let _ = std::fs::remove_file(&args[2]);
            return echo(std::os::unix::net::UnixListener::bind(&args[2]).unwrap().accept().unwrap().0);
        }
        _ => {}
    }
    let dir = tempfile::tempdir().unwrap();
    let (echo_unix, gw_unix) = (dir.path().join("echo.sock"), dir.path().join("gw.sock"));
    let me = std::env::current_exe().unwrap();
    let _echo_tcp = Proc(Command::new(&me).args(["echo-tcp", "127.0.0.1:60311"]).spawn().unwrap());
    let _echo_unix = Proc(Command::new(&me).arg("echo-unix").arg(&echo_unix).spawn().unwrap());

    // The bus: the gateway's, the watcher's and the direct reader's endpoints before the
    // nodes boot.
    let hub = Hub::new(1_000_000);
    let gw_port = hub.async_port();
    let mut watch = hub.port();
    let mut direct = SdoReader::new(hub.port(), SERIAL);
    let stop = Arc::new(AtomicBool::new(false));
    // The nodes' thread ids, for their priority in the second TPDO phase.
    let tids: Arc<Mutex<Vec<i32>>> = Arc::default();
    let sim = {
        let (port, stop, tids) = (hub.port(), stop.clone(), tids.clone());
        std::thread::spawn(move || {
            tids.lock().unwrap().push(unsafe { libc::gettid() });
            let opts = myohand_sim::serve::Options::hand(SIM, SERIAL);
            let _ = myohand_sim::serve::run_on_bus::<_, _, Port>(
                &opts,
                myohand_device::RamNvm::default(),
                port,
                None,
                stop,
            );
        })
    };
    let bare = {
        let (port, stop, tids) = (hub.port(), stop.clone(), tids.clone());
        std::thread::spawn(move || {
            tids.lock().unwrap().push(unsafe { libc::gettid() });
            myohand_sim::serve::run_bare_node(BARE, SERIAL, port, &stop)
        })
    };

    // The TPDO1 stamps of both nodes, from the start (the gateway starts them as they boot).
    let stamps: Arc<Mutex<Vec<Stamp>>> = Arc::default();
    let rt_phase = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (s, stop, rt_phase) = (stamps.clone(), stop.clone(), rt_phase.clone());
        std::thread::spawn(move || {
            realtime(70);
            while !stop.load(Ordering::Relaxed) {
                if let Ok(Some(r)) = watch.recv(Duration::from_millis(5)) {
                    if let Some(f) =
                        r.frame().filter(|f| f.id() == tpdo_cob_id(1, SIM) || f.id() == tpdo_cob_id(1, BARE))
                    {
                        let mut d = [0u8; 8];
                        d[..f.data().len()].copy_from_slice(f.data());
                        s.lock().unwrap().push((f.id(), r.at_us, d, f.data().len(), rt_phase.load(Ordering::Relaxed)));
                    }
                }
            }
        })
    };

    // The gateway as the daemon runs it: the core on its own thread, the clients' servers on
    // a one-thread runtime.
    let (gw_unix2, gw_stop) = (gw_unix.clone(), Arc::new(tokio::sync::Notify::new()));
    let gw_thread = {
        let n = gw_stop.clone();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
            rt.block_on(async move {
                let opts = Options { hands: vec![SIM], ..Options::default() };
                let mut first = Some(gw_port);
                let gw = Gateway::spawn(opts, move || Ok(first.take().expect("the bus does not fail here")));
                let l = tokio::net::TcpListener::bind("127.0.0.1:60310").await.unwrap();
                let auth = Arc::new(Auth::with_token(Token::new(TOKEN).unwrap()));
                tokio::spawn(cia309_server::serve_tcp(gw.clone(), l, auth, Default::default()));
                let l = tokio::net::UnixListener::bind(&gw_unix2).unwrap();
                tokio::spawn(cia309_server::serve_unix(gw.clone(), l, Default::default()));
                n.notified().await;
            })
        })
    };

    let hop_stop = Arc::new(tokio::sync::Notify::new());
    let hop = hop_echo("127.0.0.1:60312", hop_stop.clone());
    let mut hop_t = Lines::new(connect(|| std::net::TcpStream::connect("127.0.0.1:60312")));
    hop_t.r.get_ref().set_nodelay(true).unwrap();
    let mut echo_t = Lines::new(connect(|| std::net::TcpStream::connect("127.0.0.1:60311")));
    echo_t.r.get_ref().set_nodelay(true).unwrap();
    let mut echo_u = Lines::new(connect(|| std::os::unix::net::UnixStream::connect(&echo_unix)));
    let mut gw_t = Lines::new(connect(|| std::net::TcpStream::connect("127.0.0.1:60310")));
    gw_t.r.get_ref().set_nodelay(true).unwrap();
    gw_t.ask(&format!("auth {TOKEN}"), "OK");
    let mut gw_u = Lines::new(connect(|| std::os::unix::net::UnixStream::connect(&gw_unix)));
    std::thread::sleep(Duration::from_millis(500)); // both nodes booted and started
    let body = format!("{BARE} read 0x1018 4 u32");
    let serial = SERIAL.to_string();
    // direct (bare), echo TCP, echo Unix, ours TCP, ours Unix, direct (simulated hand), the
    // echo through a thread hop.
    let mut v: [Vec<f64>; 7] = Default::default();
    for i in 0..READS + 50 {
        let s = [
            us(direct.read(BARE)),
            echo_t.ask(&body, &body),
            echo_u.ask(&body, &body),
            gw_t.ask(&body, &serial),
            gw_u.ask(&body, &serial),
            us(direct.read(SIM)),
            hop_t.ask(&body, &body),
        ];
        // Paced: the gateway lets its clients' frames out within their share of the bus
        // (budget.rs: 1,852 frames/s at 1 Mbit/s), and back-to-back reads on this fast
        // machine would measure that limit, which the flood benchmark does, not the latency.
        std::thread::sleep(PACE);
        // The first 50 warm every path up.
        if i >= 50 {
            for (v, x) in v.iter_mut().zip(s) {
                v.push(x);
            }
        }
    }
    // The TPDO1 event timer: the gateway started both nodes at their boot-up; let it run.
    stamps.lock().unwrap().clear();
    std::thread::sleep(Duration::from_secs(TIMER_S));
    // Then both nodes under SCHED_FIFO, as the microcontrollers they stand for run alone.
    for &tid in tids.lock().unwrap().iter() {
        let param = libc::sched_param { sched_priority: 60 };
        // SAFETY: a plain system call on a thread of this process, with a valid parameter.
        if unsafe { libc::sched_setscheduler(tid, libc::SCHED_FIFO, &param) } != 0 {
            eprintln!("(SCHED_FIFO refused for the nodes: {})", std::io::Error::last_os_error());
        }
    }
    rt_phase.store(true, Ordering::Relaxed);
    std::thread::sleep(Duration::from_millis(100));
    std::thread::sleep(Duration::from_secs(TIMER_S));
    stop.store(true, Ordering::Relaxed);
    gw_stop.notify_one();
    drop(hop_t);
    hop_stop.notify_waiters();
    for t in [sim, bare, watcher, gw_thread, hop] {
        t.join().unwrap();
    }

    let [mut d, mut et, mut eu, mut ot, mut ou, mut ds, hop] = v;
    let floor = |e: &[f64]| -> Vec<f64> { e.iter().zip(&d).map(|(e, d)| e + d).collect() };
    let (mut ft, mut fu, mut fh) = (floor(&et), floor(&eu), floor(&hop));
    println!("natively on this machine, {READS} reads each, interleaved; us: median / p90 / p99 (mean)\n");
    println!("| path | ours | floor | ratio of medians (of means) |");
    println!("|---|---|---|---|");
    row(
        "the direct SDO read (the stack's SDO client on its own bus endpoint) vs itself: the bus part of the floor",
        &mut d.clone(),
        &mut d,
    );
    row("a line echoed by a do-nothing process over TCP vs itself: the socket part", &mut et.clone(), &mut et);
    row("the same over a Unix socket", &mut eu.clone(), &mut eu);
    let rt = row("**an SDO read over 309-3/TCP through the gateway vs the floor (echo over TCP + the direct read, pairwise)** (goal 1.3x)", &mut ot, &mut ft);
    let ru = row(
        "**the same over the gateway's Unix socket vs the floor over a Unix socket** (goal 1.3x)",
        &mut ou,
        &mut fu,
    );
    let rh = row(
        "the read over 309-3/TCP vs the floor of a gateway whose core has its own thread (the echo through a do-nothing core on another thread + the direct read): our own code's part",
        &mut ot.clone(),
        &mut fh,
    );
    let rs =
        row("the SDO read of the simulated hand (plant and all) vs the bare node, direct (goal 1.3x)", &mut ds, &mut d);

    // The periods of frames that repeat unchanged (the timer's, not a change of data), each
    // within one phase.
    let mut dev: std::collections::HashMap<(u16, bool), Vec<f64>> = Default::default();
    let mut last: std::collections::HashMap<u16, (u64, [u8; 8], usize, bool)> = Default::default();
    for &(id, at, data, len, rt) in stamps.lock().unwrap().iter() {
        if let Some((at0, d0, l0, rt0)) = last.insert(id, (at, data, len, rt)) {
            if (d0, l0, rt0) == (data, len, rt) {
                dev.entry((id, rt)).or_default().push((at as f64 - at0 as f64 - 20_000.0).abs());
            }
        }
    }
    let mut jitter = |node: u8, rt: bool| {
        let v = dev.entry((tpdo_cob_id(1, node), rt)).or_default();
        assert!(v.len() > 100, "too few TPDO1 periods of node {node}: {}", v.len());
        (v.len(), pct(v, 50.0), pct(v, 99.0), pct(v, 100.0))
    };
    let mut s99 = [0.0; 2];
    for (i, rt) in [false, true].into_iter().enumerate() {
        let ((sn, s50, sp99, smax), (bn, b50, b99, bmax)) = (jitter(SIM, rt), jitter(BARE, rt));
        s99[i] = sp99;
        println!(
            "| TPDO1 event timer (20 ms), deviation of each period, us: median / p99 / max, the simulated hand ({sn} periods) vs the bare node ({bn}), {} (goal: p99 <= 1,000 us) | {s50:.0} / {sp99:.0} / {smax:.0} | {b50:.0} / {b99:.0} / {bmax:.0} | {} |",
            if rt { "both under SCHED_FIFO" } else { "at the normal priority" },
            if sp99 <= 1000.0 { "met" } else { "not met" }
        );
    }
    let [s99, s99_rt] = s99;
    println!(
        "\nratios: 309-3/TCP {rt:.2}x, Unix {ru:.2}x the floor ({rh:.2}x the floor with the core's thread hop); the simulated hand's read {rs:.2}x the bare node's; TPDO1 p99 {s99:.0} us ({s99_rt:.0} us under SCHED_FIFO)"
    );
}
