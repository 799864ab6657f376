//! Figures over real SocketCAN, each beside a peer in the same run (run with vcan0 up, inside
//! `tools/vcan-vm` where the kernel has no CAN: `tools/bench-vcan`):
//!
//! 1. throughput: our SocketCAN backend sending and receiving, beside can-utils' `cangen`
//!    sending and `candump` receiving;
//! 2. frame round trip between two of our sockets;
//! 3. SDO read round trip through the gateway (309-3 over TCP and its Unix socket) to the
//!    simulated hand, beside python-canopen doing the same read on the same bus, and beside
//!    the physical floor of any gateway: a line echoed by a do-nothing process over the same
//!    kind of socket plus the SDO read by the fastest client on the bus;
//! 4. the gateway under a fully loaded bus (8,000 PDOs/s decoded and streamed over SSE): its
//!    share of one core, and frames lost.
//!
//! Prints a table; absolute figures under TCG emulation are slow, the ratios are the point.

use std::collections::HashMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use myohand_bus::canbus::CanFrame;
use myohand_bus::canbus::{BusError, CanBus, SocketCan};

use myohand_tests::{env_or as env, Proc};

const N: u64 = 50_000;

/// Sends `n` frames as fast as the interface takes them.
fn blast(n: u64, id: u16) -> Duration {
    let mut tx = SocketCan::open("vcan0").expect("vcan0");
    let t = Instant::now();
    let mut i = 0u64;
    while i < n {
        match tx.send(&CanFrame::new(id, &i.to_le_bytes()).unwrap()) {
            Ok(()) => i += 1,
            Err(BusError::QueueFull) => std::thread::yield_now(),
            Err(e) => panic!("{e}"),
        }
    }
    t.elapsed()
}

/// Receives frames of `id` until `n` or 1 s of silence; (count, time from first to last).
fn drain(rx: &mut SocketCan, n: u64, id: u16) -> (u64, Duration) {
    let mut got = 0;
    let mut first = None;
    let mut last = Instant::now();
    while got < n {
        match rx.recv(Duration::from_secs(1)) {
            Ok(Some(r)) if r.frame().is_some_and(|f| f.id() == id) => {
                got += 1;
                last = Instant::now();
                first.get_or_insert(last);
            }
            Ok(Some(_)) => {}
            _ => break,
        }
    }
    (got, first.map_or(Duration::ZERO, |f| last - f))
}

fn rate(n: u64, d: Duration) -> f64 {
    n as f64 / d.as_secs_f64().max(1e-9)
}

fn cpu_ticks(pid: u32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let after = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields after the command: state is [0]; utime [11], stime [12].
    f.get(11).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0)
        + f.get(12).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0)
}

/// `n` 309-3 requests on one session, one at a time; each answer must contain `expect`.
/// Each request goes out in one write (a formatted write would send each piece on its own).
fn timed_requests(mut tx: impl Write, rx: impl Read, n: usize, body: &str, expect: &str) -> Duration {
    let mut r = BufReader::new(rx);
    let mut line = String::new();
    let t = Instant::now();
    for i in 0..n {
        tx.write_all(format!("[{i}] {body}\n").as_bytes()).unwrap();
        line.clear();
        r.read_line(&mut line).unwrap();
        assert!(line.contains(expect), "`{body}`: {line}");
    }
    t.elapsed()
}

use myohand_tests::{echo, SdoReader};

/// `n` requests to a fresh echo process over TCP (`tcp`) or a Unix socket: the round trip any
/// gateway reached that way costs at least.
fn echo_floor(n: usize, tcp: bool) -> Duration {
    let me = std::env::current_exe().unwrap();
    let (mode, addr) = if tcp { ("echo-tcp", "127.0.0.1:60201") } else { ("echo-unix", "/tmp/vcan-bench-echo.sock") };
    let _p = Proc(Command::new(me).args([mode, addr]).spawn().expect("the echo process"));
    let t = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(50));
        if tcp {
            if let Ok(s) = TcpStream::connect(addr) {
                s.set_nodelay(true).unwrap();
                timed_requests(s.try_clone().unwrap(), &s, 20, "x", "x");
                break timed_requests(s.try_clone().unwrap(), s, n, "16 read 0x1018 4 u32", "read");
            }
        } else if let Ok(s) = std::os::unix::net::UnixStream::connect(addr) {
            timed_requests(s.try_clone().unwrap(), &s, 20, "x", "x");
            break timed_requests(s.try_clone().unwrap(), s, n, "16 read 0x1018 4 u32", "read");
        }
        assert!(t.elapsed() < Duration::from_secs(10), "the echo process did not listen");
    }
}

/// `vcan-bench line-to-frame ADDR` (`http-to-frame`): the floor of a command through any
/// gateway. For each line (each HTTP request, up to its blank line) from one TCP client it
/// sends one CAN frame, NMT start node 17, and answers; no parsing, no runtime. Clients are
/// served one after another.
fn line_to_frame(addr: &str, http: bool) {
    let mut bus = SocketCan::open("vcan0").expect("vcan0");
    for s in std::net::TcpListener::bind(addr).expect("bind").incoming() {
        let s = s.expect("a client");
        s.set_nodelay(true).unwrap();
        let mut r = BufReader::new(s);
        let mut line = Vec::new();
        while r.read_until(b'\n', &mut line).map(|n| n > 0).unwrap_or(false) {
            if http && line != b"\r\n" {
                line.clear();
                continue;
            }
            bus.send(&start(17)).unwrap();
            let answer: &[u8] =
                if http { b"HTTP/1.1 200 OK\r\ncontent-length: 11\r\n\r\n{\"ok\":true}" } else { b"OK\n" };
            if r.get_mut().write_all(answer).is_err() {
                break;
            }
            line.clear();
        }
    }
}

/// A socket on vcan0 whose frames carry the kernel's arrival stamp: on vcan a frame arrives
/// within its sender's send call, so the stamp is when the sender put it on the bus.
struct Stamped(socketcan::CanSocket);

impl Stamped {
    fn open() -> Stamped {
        use socketcan::{Socket, SocketOptions};
        let sock = socketcan::CanSocket::open("vcan0").expect("vcan0");
        sock.set_recv_timestamp(true).expect("SO_TIMESTAMP");
        sock.set_read_timeout(Duration::from_secs(2)).unwrap();
        Stamped(sock)
    }

    /// When the next NMT start of node 17 went on the bus.
    fn nmt_start_17(&self) -> std::time::SystemTime {
        use socketcan::{EmbeddedFrame, Frame, Socket};
        loop {
            let (f, at) = self.0.read_frame_with_timestamp().expect("the command's frame");
            if f.raw_id() == 0 && !f.is_error_frame() && f.data() == [0x01, 17] {
                return at;
            }
        }
    }
}

/// `n` commands, each sent by `send` and answered through `answer`: from the send to the
/// command's frame on the bus (us).
fn command_to_frame(n: usize, mut send: impl FnMut(usize), mut answer: impl FnMut()) -> Vec<f64> {
    let bus = Stamped::open();
    (0..n)
        .map(|i| {
            let t = std::time::SystemTime::now();
            send(i);
            let at = bus.nmt_start_17();
            answer();
            at.duration_since(t).map_or(0.0, |d| d.as_secs_f64() * 1e6)
        })
        .collect()
}

/// One HTTP/1.1 answer on a kept-alive connection, read to its content length.
fn http_answer(r: &mut BufReader<TcpStream>) {
    let (mut line, mut length) = (String::new(), 0usize);
    loop {
        line.clear();
        r.read_line(&mut line).unwrap();
        if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
            length = v.trim().parse().unwrap();
        }
        if line == "\r\n" {
            break;
        }
    }
    let mut body = vec![0u8; length];
    r.read_exact(&mut body).unwrap();
    assert!(String::from_utf8_lossy(&body).contains("\"ok\":true"), "{}", String::from_utf8_lossy(&body));
}

/// NMT start of node 17 sent `n` times over 309-3/TCP and over HTTP, to the gateway (TCP
/// 60200, HTTP 18200) and to the floor processes: the latency to the frame on the bus.
fn commands_to_frames(n: usize) {
    let over_309 = |addr: &str, ours: bool| {
        let s = if ours { gw_session(addr) } else { TcpStream::connect(addr).expect("309-3") };
        s.set_nodelay(true).unwrap();
        let (mut tx, mut r, mut line) = (s.try_clone().unwrap(), BufReader::new(s), String::new());
        command_to_frame(
            n,
            |i| tx.write_all(format!("[{i}] 17 start\n").as_bytes()).unwrap(),
            || {
                line.clear();
                r.read_line(&mut line).unwrap();
                assert!(line.contains("OK"), "{line}");
            },
        )
    };
    let over_http = |addr: &str, ours: bool| {
        let s = TcpStream::connect(addr).expect("HTTP");
        s.set_nodelay(true).unwrap();
        let mut r = BufReader::new(s.try_clone().unwrap());
        let auth = if ours { format!("Authorization: Bearer {}\r\n", gw_token()) } else { String::new() };
        let req =
            format!("POST /api/nodes/17/nmt/start HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}content-length: 0\r\n\r\n");
        let mut tx = s.try_clone().unwrap();
        command_to_frame(n, |_| tx.write_all(req.as_bytes()).unwrap(), || http_answer(&mut r))
    };
    let floor = |mode: &str, addr: &str, http: bool| {
        let me = std::env::current_exe().unwrap();
        let _p = Proc(Command::new(me).args([mode, addr]).spawn().expect("the floor process"));
        let t = Instant::now();
        while TcpStream::connect(addr).is_err() {
            std::thread::sleep(Duration::from_millis(50));
            assert!(t.elapsed() < Duration::from_secs(10), "the floor process did not listen");
        }
        if http {
            over_http(addr, false)
        } else {
            over_309(addr, false)
        }
    };
    let rows = [
        ("309-3 over TCP", over_309("127.0.0.1:60200", true), floor("line-to-frame", "127.0.0.1:60203", false)),
        (
            "HTTP (POST .../nmt/start)",
            over_http("127.0.0.1:18200", true),
            floor("http-to-frame", "127.0.0.1:60204", true),
        ),
    ];
    for (path, mut ours, mut theirs) in rows {
        let (m, f) = (percentile(&mut ours, 0.5), percentile(&mut theirs, 0.5));
        println!(
            "| **a command over {path} to its frame on the bus (NMT start, {n}), us: median / p90 / p99, the gateway vs the floor (a do-nothing process that sends a frame per request)** | {m:.0} / {:.0} / {:.0} | {f:.0} / {:.0} / {:.0} | {:.2}x the floor |",
            percentile(&mut ours, 0.9),
            percentile(&mut ours, 0.99),
            percentile(&mut theirs, 0.9),
            percentile(&mut theirs, 0.99),
            m / f
        );
    }
}

/// Over TCP to the gateway.
fn tcp_requests(n: usize, body: &str, expect: &str) -> Duration {
    let s = gw_session("127.0.0.1:60200");
    timed_requests(s.try_clone().unwrap(), s, n, body, expect)
}

/// Over the gateway's Unix socket (an app on the same board).
fn unix_requests(n: usize, body: &str, expect: &str) -> Duration {
    let s = std::os::unix::net::UnixStream::connect("/tmp/vcan-bench-gw.sock").expect("the gateway's socket");
    timed_requests(s.try_clone().unwrap(), s, n, body, expect)
}

/// The stack's own SDO client (the CLI's, the gateway core's) directly on SocketCAN.
fn direct_reads(n: usize) -> Duration {
    let mut r = reader();
    (0..n).map(|_| r.read(16)).sum()
}

/// One SDO client on its own vcan0 socket, reading the serial (1) of a node.
fn reader() -> SdoReader<SocketCan> {
    SdoReader::new(SocketCan::open("vcan0").expect("vcan0"), 1)
}

/// The firmware's CANopen node alone (no plant, no hand application) on vcan0, in its own
/// process like the simulated hand (under emulation a switch between processes costs far
/// more than one between threads): the bare node the simulated hand is compared with.
fn spawn_bare_node(id: u8) -> Proc {
    let me = std::env::current_exe().unwrap();
    let p = Proc(Command::new(me).args(["bare-node", &id.to_string()]).spawn().expect("the bare node"));
    // Its first heartbeat says it is up.
    let mut bus = SocketCan::open("vcan0").expect("vcan0");
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(20) {
        if let Ok(Some(got)) = bus.recv(Duration::from_millis(100)) {
            if got.frame().is_some_and(|f| f.id() == myohand_wire::cob::error_control(id)) {
                return p;
            }
        }
    }
    panic!("the bare node did not start");
}

/// `vcan-bench bare-node ID`: the bare node's loop (waits until its next deadline, at most
/// 1 ms, for a frame).
fn bare_node(id: u8) {
    let bus = SocketCan::open("vcan0").unwrap();
    myohand_sim::serve::run_bare_node(id, 1, bus, &std::sync::atomic::AtomicBool::new(false));
}

/// The bound the vcan tier holds: the simulated hand's SDO round trip within this factor of
/// the bare node's in the same run (issue 13). The TPDO1 event timer's p99 jitter goal is
/// reported beside the bare node's (under emulation the machine's scheduling dominates it).
const SIM_RTT_BOUND: f64 = 1.3;
const TPDO_JITTER_BOUND_US: f64 = 1000.0;

/// The deviations from 20 ms of the TPDO periods of `ids` (frames that repeat unchanged: the
/// timer's, not a change of data) for `secs`: as the kernel stamped each frame's arrival on
/// this socket (SO_TIMESTAMP), and as this process read it. On vcan a frame arrives within
/// its sender's own send call, so the stamps are the senders' send times, free of this
/// process's wake-ups, which the second figure includes.
fn tpdo_deviations(ids: &[u16], secs: u64) -> (HashMap<u16, Vec<f64>>, HashMap<u16, Vec<f64>>) {
    use socketcan::{EmbeddedFrame, Frame, Socket, SocketOptions};
    let sock = socketcan::CanSocket::open("vcan0").expect("vcan0");
    sock.set_recv_timestamp(true).expect("SO_TIMESTAMP");
    // Only the end of the run waits on this (jiffy-rounded) timeout, never a figure.
    sock.set_read_timeout(Duration::from_millis(50)).unwrap();
    let mut last: HashMap<u16, (f64, f64, Vec<u8>)> = HashMap::new();
    let (mut stamped, mut woken): (HashMap<u16, Vec<f64>>, HashMap<u16, Vec<f64>>) = Default::default();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(secs) {
        let Ok((f, at)) = sock.read_frame_with_timestamp() else { continue };
        let seen = t0.elapsed().as_secs_f64() * 1e6;
        let id = f.raw_id() as u16;
        if f.is_remote_frame() || f.is_error_frame() || !ids.contains(&id) {
            continue;
        }
        let at = at.duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64() * 1e6;
        let data = f.data().to_vec();
        if let Some((at0, seen0, prev)) = last.insert(id, (at, seen, data.clone())) {
            if prev == data {
                stamped.entry(id).or_default().push((at - at0 - 20_000.0).abs());
                woken.entry(id).or_default().push((seen - seen0 - 20_000.0).abs());
            }
        }
    }
    (stamped, woken)
}

fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// The simulated hand (`myohand-sim --bus vcan0`, node 18, plant and all) beside the bare
/// node (16) in the same run: the SDO read round trip, reads interleaved so both see the
/// same machine; then both nodes operational and the TPDO1 event timer (20 ms) timed from
/// the frames that repeat unchanged (the timer's, not a change of data). Returns whether
/// the round trip's bound holds.
fn sim_hand_latency(bare_pid: u32, reads: usize, timer_s: u64) -> bool {
    let mut r = reader();
    let sim_proc = Proc(
        Command::new(env("MYOHAND_SIM", "target/debug/myohand-sim"))
            .args(["--bus", "vcan0", "--node-id", "18", "--seconds", "300"])
            .stderr(Stdio::null())
            .spawn()
            .expect("myohand-sim"),
    );
    // The simulated hand's boot-up or first heartbeat.
    let t = Instant::now();
    loop {
        assert!(t.elapsed() < Duration::from_secs(20), "the simulated hand did not boot on vcan0");
        if let Ok(Some(got)) = r.bus.recv(Duration::from_millis(100)) {
            if got.frame().is_some_and(|f| f.id() == myohand_wire::cob::error_control(18)) {
                break;
            }
        }
    }
    for _ in 0..20 {
        r.read(16);
        r.read(18);
    }
    let (mut bare, mut sim) = (vec![], vec![]);
    let (c_sim, c_bare, t_reads) = (cpu_ticks(sim_proc.0.id()), cpu_ticks(bare_pid), Instant::now());
    for _ in 0..reads {
        bare.push(r.read(16).as_secs_f64() * 1e6);
        sim.push(r.read(18).as_secs_f64() * 1e6);
    }
    let span = t_reads.elapsed().as_secs_f64();
    let share = |ticks: u64| ticks as f64 / 100.0 / span * 100.0; // USER_HZ = 100
    println!(
        "| CPU share of one core during those reads: the simulated hand vs the bare node | {:.1} % | {:.1} % | |",
        share(cpu_ticks(sim_proc.0.id()) - c_sim),
        share(cpu_ticks(bare_pid) - c_bare)
    );
    let (bare_mean, sim_mean) = (bare.iter().sum::<f64>() / reads as f64, sim.iter().sum::<f64>() / reads as f64);
    let (sim_median, bare_median) = (percentile(&mut sim, 0.5), percentile(&mut bare, 0.5));
    // The bound on the medians: under emulation on a shared machine a read now and then
    // waits tens of ms for the VM to be scheduled, whichever node it asks, and one such wait
    // moves a mean more than the simulated hand's own cost does.
    let ratio = sim_median / bare_median;
    println!(
        "| SDO read round trip, us: the simulated hand (plant and all, `myohand-sim --bus`) vs the bare node, {reads} reads each interleaved: median (mean, p99) | {sim_median:.0} ({sim_mean:.0}, {:.0}) | {bare_median:.0} ({bare_mean:.0}, {:.0}) | {ratio:.2}x (bound {SIM_RTT_BOUND}) |",
        percentile(&mut sim, 0.99),
        percentile(&mut bare, 0.99),
    );
    // Both operational; TPDO1 of each (0x190 + id).
    r.bus.send(&start(16)).unwrap();
    r.bus.send(&start(18)).unwrap();
    let (stamped, woken) = tpdo_deviations(&[0x190, 0x192], timer_s);
    let row = |m: &std::collections::HashMap<u16, Vec<f64>>, id: u16| {
        let mut v = m.get(&id).cloned().unwrap_or_default();
        if v.is_empty() {
            return (f64::INFINITY, 0);
        }
        (percentile(&mut v, 0.99), v.len())
    };
    let ((sim_j, sim_n), (bare_j, _)) = (row(&stamped, 0x192), row(&stamped, 0x190));
    let ((sim_w, _), (bare_w, bare_n)) = (row(&woken, 0x192), row(&woken, 0x190));
    println!(
        "| **TPDO1 event timer (20 ms), p99 deviation from 20 ms, us, as the kernel stamped each frame's arrival: the simulated hand ({sim_n} periods) vs the bare node ({bare_n})** | {sim_j:.0} | {bare_j:.0} | goal {TPDO_JITTER_BOUND_US:.0} us: {} |",
        if sim_j <= TPDO_JITTER_BOUND_US { "met" } else { "not met" }
    );
    println!(
        "| the same periods as this process saw them once woken (its own scheduling added) | {sim_w:.0} | {bare_w:.0} | |"
    );
    ratio <= SIM_RTT_BOUND
}

/// The token the gateway on 60200 made at its start (its user's token file, as the CLI reads it).
fn gw_token() -> String {
    myohand_master::token_file::read(60200).ok().flatten().expect("the gateway's token file")
}

/// A 309-3 session to the gateway, authenticated.
fn gw_session(addr: &str) -> TcpStream {
    let s = TcpStream::connect(addr).expect("the gateway");
    s.set_nodelay(true).unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    (&s).write_all(format!("auth {}\n", gw_token()).as_bytes()).unwrap();
    let mut ok = String::new();
    r.read_line(&mut ok).unwrap();
    assert_eq!(ok, "OK\r\n", "authenticated");
    s
}

fn http_get(path: &str) -> String {
    let mut s = TcpStream::connect("127.0.0.1:18200").expect("the gateway's HTTP");
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {}\r\nConnection: close\r\n\r\n",
        gw_token()
    )
    .unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default()
}

fn main() {
    // `vcan-bench sdo`: the SDO section alone (for profiling the gateway's path).
    // `vcan-bench sim-hand [--check]`: the simulated hand beside the bare node.
    // `vcan-bench echo-tcp ADDR` / `echo-unix PATH`: the floor's echo process (spawned below).
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("bare-node") => return bare_node(args[2].parse().expect("a node id")),
        Some("echo-tcp") => return echo(std::net::TcpListener::bind(&args[2]).expect("bind").accept().unwrap().0),
        Some("line-to-frame") => return line_to_frame(&args[2], false),
        Some("http-to-frame") => return line_to_frame(&args[2], true),
        Some("echo-unix") => {
            let _ = std::fs::remove_file(&args[2]);
            let l = std::os::unix::net::UnixListener::bind(&args[2]).expect("bind");
            return echo(l.accept().unwrap().0);
        }
        _ => {}
    }
    let mode = args.get(1).map(String::as_str);
    println!("| figure (vcan0, in the VM) | ours | peer | ratio |");
    println!("|---|---|---|---|");
    if mode.is_none() {
        throughput_and_round_trip();
    }
    // The bare node every SDO figure reads from.
    let _bare = spawn_bare_node(16);
    match mode {
        // `vcan-bench sim-hand [--check]`: the simulated hand beside the bare node; with
        // `--check` (the vcan tier) the exit code says whether the bounds hold.
        Some("sim-hand") => {
            let held = sim_hand_latency(_bare.0.id(), 200, 10);
            if args.get(2).map(String::as_str) == Some("--check") && !held {
                eprintln!("vcan-bench: the simulated hand is past its bound (SDO round trip within {SIM_RTT_BOUND}x of the bare node's)");
                std::process::exit(1);
            }
        }
        Some("sdo") => sdo_and_load(true),
        _ => {
            sim_hand_latency(_bare.0.id(), 400, 20);
            sdo_and_load(false);
        }
    }
}

fn throughput_and_round_trip() {
    // 1. Throughput.
    let mut rx = SocketCan::open("vcan0").expect("vcan0");
    let sender = std::thread::spawn(|| blast(N, 0x181));
    let (got, span) = drain(&mut rx, N, 0x181);
    let sent = sender.join().unwrap();
    let ours_tx = rate(N, sent);
    let ours_rx = rate(got, span);
    let loss_ours = N - got;

    let mut dump = Proc(
        Command::new("candump")
            .args(["-r", "16777216", "vcan0,182:7FF"])
            .stdout(Stdio::piped())
            .spawn()
            .expect("candump"),
    );
    let out = dump.0.stdout.take().unwrap();
    let counter = std::thread::spawn(move || {
        let mut r = BufReader::new(out);
        let (mut n, mut line) = (0u64, String::new());
        let mut first = None;
        let mut last = Instant::now();
        while n < N && r.read_line(&mut line).map(|k| k > 0).unwrap_or(false) {
            n += 1;
            last = Instant::now();
            first.get_or_insert(last);
            line.clear();
        }
        (n, first.map_or(Duration::ZERO, |f| last - f))
    });
    std::thread::sleep(Duration::from_millis(300));
    blast(N, 0x182);
    std::thread::sleep(Duration::from_millis(1500));
    drop(dump);
    let (dumped, dump_span) = counter.join().unwrap();
    let candump_rx = rate(dumped, dump_span);

    let receiver = std::thread::spawn(|| {
        let mut rx2 = SocketCan::open("vcan0").expect("vcan0");
        drain(&mut rx2, N, 0x183)
    });
    std::thread::sleep(Duration::from_millis(200));
    let t = Instant::now();
    let st = Command::new("cangen")
        .args(["vcan0", "-g", "0", "-p", "10", "-n", &N.to_string(), "-I", "183", "-L", "8"])
        .status()
        .expect("cangen");
    let cangen_time = t.elapsed();
    assert!(st.success());
    let (got2, _) = receiver.join().unwrap();
    let cangen_tx = rate(N, cangen_time);
    println!(
        "| frames sent per s (ours vs cangen -g 0) | {ours_tx:.0} | {cangen_tx:.0} | {:.2} |",
        ours_tx / cangen_tx
    );
    println!(
        "| frames received per s (ours vs candump) | {ours_rx:.0} | {candump_rx:.0} | {:.2} |",
        ours_rx / candump_rx.max(1.0)
    );
    println!(
        "| frames lost of {N} (ours rx of ours tx / ours rx of cangen / candump of ours) | {loss_ours} / {} | {} | |",
        N - got2,
        N - dumped
    );

    // 2. Frame round trip between two sockets.
    let echo = std::thread::spawn(|| {
        let mut s = SocketCan::open("vcan0").unwrap();
        let mut n = 0;
        while n < 2000 {
            if let Ok(Some(r)) = s.recv(Duration::from_secs(2)) {
                if r.frame().is_some_and(|f| f.id() == 0x100) {
                    s.send(&CanFrame::new(0x101, &[1; 8]).unwrap()).unwrap();
                    n += 1;
                }
            } else {
                break;
            }
        }
    });
    std::thread::sleep(Duration::from_millis(100));
    let mut me = SocketCan::open("vcan0").unwrap();
    let t = Instant::now();
    for _ in 0..2000 {
        me.send(&CanFrame::new(0x100, &[0; 8]).unwrap()).unwrap();
        loop {
            match me.recv(Duration::from_secs(2)).unwrap() {
                Some(r) if r.frame().is_some_and(|f| f.id() == 0x101) => break,
                Some(_) => {}
                None => panic!("echo lost"),
            }
        }
    }
    let rt = t.elapsed().as_secs_f64() / 2000.0 * 1e6;
    echo.join().unwrap();
    let wire = 2.0 * myohand_bus::timing::frame_time_ns(0x100, &[0; 8], 1_000_000) as f64 / 1000.0;
    println!(
        "| frame round trip (us; peer: two 8-byte frames' wire time at 1 Mbit/s) | {rt:.1} | {wire:.1} | {:.2} |",
        wire / rt
    );
}

fn sdo_and_load(only_sdo: bool) {
    // 3. SDO round trip: the gateway vs python-canopen, same node, same bus. The node is the
    // firmware's CANopen node alone (no plant: under emulation the physics would dominate).
    let gw = Proc(
        Command::new(env("MYOHAND_GATEWAY", "target/debug/myohand-gateway"))
            .args([
                "--unix",
                "/tmp/vcan-bench-gw.sock",
                "--bus",
                "vcan0",
                "--listen",
                "127.0.0.1:60200",
                "--http",
                "127.0.0.1:18200",
                "--hand",
                "16",
                "--hand",
                "17",
                "--seconds",
                "300",
            ])
            .stderr(Stdio::null())
            .spawn()
            .expect("myohand-gateway"),
    );
    std::thread::sleep(Duration::from_millis(1500));
    let reads = 300;
    const READ: &str = "16 read 0x1018 4 u32";
    let per_request = |d: Duration| d.as_secs_f64() / reads as f64 * 1e6;
    tcp_requests(20, READ, "] 1"); // warm up
    let ours = per_request(tcp_requests(reads, READ, "] 1"));
    // Requests that stay in the gateway (no bus): the TCP and runtime share of a round trip.
    let local = per_request(tcp_requests(reads, "set sdo_timeout 1000", "OK"));
    let unix = per_request(unix_requests(reads, READ, "] 1"));
    let direct = direct_reads(reads).as_secs_f64() / reads as f64 * 1e6;
    let floor_tcp = per_request(echo_floor(reads, true));
    let floor_unix = per_request(echo_floor(reads, false));
    let py = myohand_tests::python();
    let out = Command::new(&py)
        .args([
            "-c",
            "import canopen,time,sys\nn=canopen.Network();n.connect(interface='socketcan',channel='vcan0')\nnode=canopen.RemoteNode(16,None);n.add_node(node)\nfor _ in range(20): node.sdo.upload(0x1018,4)\nN=int(sys.argv[1]);t=time.perf_counter()\nfor _ in range(N): node.sdo.upload(0x1018,4)\nprint((time.perf_counter()-t)/N*1e6)\nn.disconnect()",
            &reads.to_string(),
        ])
        .output()
        .expect("python-canopen");
    let theirs: f64 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap_or(f64::NAN);
    println!(
        "| SDO read round trip, us (gateway 309-3 over TCP vs python-canopen direct) | {ours:.0} | {theirs:.0} | {:.1}x faster |",
        theirs / ours
    );
    println!("| of which a 309-3 request answered by the gateway itself (TCP + runtime), us | {local:.0} | | |");
    println!("| SDO read round trip, us (gateway 309-3 over its Unix socket vs python-canopen direct) | {unix:.0} | {theirs:.0} | {:.1}x faster |", theirs / unix);
    println!("| SDO read round trip, us (our SDO client direct on SocketCAN vs python-canopen direct) | {direct:.0} | {theirs:.0} | {:.1}x faster |", theirs / direct);
    // The physical floor of "through a gateway": a line echoed by a process that does nothing
    // else, plus the SDO read on the bus by the fastest client; any gateway costs at least this.
    let ft = floor_tcp + direct;
    let fu = floor_unix + direct;
    println!("| floor over TCP, us: a line echoed by a do-nothing process ({floor_tcp:.0}) + the direct SDO read, vs the gateway over TCP | {ours:.0} | {ft:.0} | {:.2}x the floor |", ours / ft);
    println!("| floor over a Unix socket, us: the same ({floor_unix:.0} + direct), vs the gateway's Unix socket | {unix:.0} | {fu:.0} | {:.2}x the floor |", unix / fu);
    commands_to_frames(reads);
    println!("| python-canopen's read / 5 (the goal), us, beside the TCP floor and the Unix floor | {:.0} | {ft:.0} / {fu:.0} | goal {} the TCP floor |", theirs / 5.0, if theirs / 5.0 < ft { "below" } else { "above" });
    // The latency distribution with 1, 8 and 64 clients at once, each its own TCP session
    // reading one after another (the reads share the one bus and the one node).
    for clients in [1usize, 8, 64] {
        let each = (400 / clients).max(10);
        let threads: Vec<_> = (0..clients)
            .map(|_| {
                std::thread::spawn(move || {
                    let s = gw_session("127.0.0.1:60200");
                    let mut r = BufReader::new(s.try_clone().unwrap());
                    let mut tx = s;
                    let mut line = String::new();
                    (0..each)
                        .map(|i| {
                            let t = Instant::now();
                            tx.write_all(format!("[{i}] {READ}\n").as_bytes()).unwrap();
                            line.clear();
                            r.read_line(&mut line).unwrap();
                            assert!(line.contains("] 1"), "{line}");
                            t.elapsed().as_secs_f64() * 1e6
                        })
                        .collect::<Vec<f64>>()
                })
            })
            .collect();
        let mut all: Vec<f64> = threads.into_iter().flat_map(|t| t.join().unwrap()).collect();
        let n = all.len();
        println!(
            "| SDO read over 309-3/TCP with {clients} client(s) at once ({n} reads): median / p90 / p99, us | {:.0} / {:.0} / {:.0} | | |",
            percentile(&mut all, 0.5),
            percentile(&mut all, 0.9),
            percentile(&mut all, 0.99)
        );
    }
    if only_sdo {
        return;
    }

    // 4. A fully loaded bus: 8,000 PDO frames/s for 5 s, decoded and streamed to an SSE client.
    let mut sse = Proc(
        Command::new("curl")
            .args(["-sN", "-H", &format!("Authorization: Bearer {}", gw_token()), "http://127.0.0.1:18200/api/events"])
            .stdout(Stdio::piped())
            .spawn()
            .expect("curl"),
    );
    let sse_out = sse.0.stdout.take().unwrap();
    let sse_count = std::thread::spawn(move || {
        let mut r = BufReader::new(sse_out);
        let (mut n, mut line) = (0u64, String::new());
        while r.read_line(&mut line).map(|k| k > 0).unwrap_or(false) {
            if line.contains("\"event\":\"pdo\"") && line.contains("\"node\":17") {
                n += 1;
            }
            line.clear();
        }
        n
    });
    // candump on the same bus at the same time: what receiving alone costs a C peer here.
    let mut peer = Proc(
        Command::new("candump").args(["-r", "16777216", "vcan0"]).stdout(Stdio::piped()).spawn().expect("candump"),
    );
    let peer_out = peer.0.stdout.take().unwrap();
    std::thread::spawn(move || std::io::copy(&mut BufReader::new(peer_out), &mut std::io::sink()));
    std::thread::sleep(Duration::from_millis(300));
    let stats_before = http_get("/api/stats");
    let pid = gw.0.id();
    let c0 = cpu_ticks(pid);
    let p0 = cpu_ticks(peer.0.id());
    let t = Instant::now();
    // 40,000 TPDO1 frames of a second hand, node 17 (declared with --hand 17), at 125 us.
    let pdo_frames = 40_000u64;
    let mut tx = SocketCan::open("vcan0").unwrap();
    let period = Duration::from_micros(125);
    for i in 0..pdo_frames {
        let due = t + period * i as u32;
        while Instant::now() < due {
            std::hint::spin_loop();
        }
        let b = (i as u16).to_le_bytes();
        while let Err(BusError::QueueFull) =
            tx.send(&CanFrame::new(0x191, &[2, 1, b[0], b[1], 0xC2, 0x01, 0, 0]).unwrap())
        {}
    }
    let wall = t.elapsed();
    std::thread::sleep(Duration::from_millis(500));
    let cpu = (cpu_ticks(pid) - c0) as f64 / 100.0; // USER_HZ = 100
    let peer_cpu = (cpu_ticks(peer.0.id()) - p0) as f64 / 100.0;
    drop(peer);
    let stats_after = http_get("/api/stats");
    drop(sse);
    let streamed = sse_count.join().unwrap();
    let pdos = |s: &str| {
        serde_json::from_str::<serde_json::Value>(s).ok().and_then(|v| v["core"]["pdos"].as_u64()).unwrap_or(0)
    };
    let decoded = pdos(&stats_after) - pdos(&stats_before);
    let share = cpu / (wall.as_secs_f64() + 0.5) * 100.0;
    let peer_share = peer_cpu / (wall.as_secs_f64() + 0.5) * 100.0;
    println!(
        "| {:.0} PDO frames/s: share of one core, gateway (decode + SSE) vs candump (print) | {share:.1} % | {peer_share:.1} % | {:.2} |",
        pdo_frames as f64 / wall.as_secs_f64(),
        share / peer_share.max(0.01)
    );
    println!("| of {pdo_frames} frames: decoded by the gateway / streamed to the SSE client (curl) | {decoded} / {streamed} | | |");
}

/// The NMT start of one node.
fn start(node: u8) -> CanFrame {
    myohand_wire::nmt::NmtFrame::new(myohand_wire::nmt::NmtCommand::StartRemoteNode, node).to_frame()
}
