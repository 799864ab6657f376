//! The bus core under a client flood (issue 14 item 2), on this machine in real time: two
//! simulated hands on the in-process hub (node 16 measured, node 17 the flood's target), the
//! gateway as the daemon runs it (the clients' servers on a one-thread runtime), and for 6 s
//! idle then 6 s under a flood of clients:
//! - 1,000 HTTP requests/s (`GET /api/nodes`, which the core answers, on 10 keep-alive
//!   connections);
//! - 100 SSE subscribers (every PDO of both hands serialized to JSON for each);
//! - 8 309-3 clients pipelining 16 SDO reads of node 17 at a time;
//! - 200 idle connections (100 on 309-3, 100 on HTTP).
//!
//! The simulated hands and the measuring threads run under SCHED_FIFO (they stand for
//! hardware of their own and for the instrument: the flood's generator shares this machine's
//! 2 cores, where on a board the clients are other machines); the gateway's threads run as
//! the gateway runs them.
//!
//! Measured throughout: the master heartbeat's period (20 ms here, on the hub's clock, when
//! the core sent each one) and one SDO read of node 16 every 20 ms through the core (from a
//! thread of its own, the core's path: request channel, bus, hand, answer), plus the same read
//! over a 309-3 session of its own (the clients' path, which the flood shares by design).
//! Run three times in one go, side by side: the core as a task on the clients' thread (how
//! the gateway ran before; the control), on its own thread (`Gateway::spawn`), and on its own
//! thread at a real-time priority (`--rt-priority`, which needs root or CAP_SYS_NICE; the
//! gateway says when it is refused). The flood's own load runs on this machine's 2 cores
//! too, where a board's clients are elsewhere: the harder case. **Goal:** the heartbeat
//! jitter and the core's SDO read the same within 1 ms, idle and flooded.
//!
//! `cargo bench -p myohand-gateway --bench flood`

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use myohand_bus::canbus::{CanBus, Hub};
use myohand_gateway::auth::{Auth, Token};
use myohand_gateway::shell::{Gateway, Options};
use myohand_gateway::{cia309_server, http};
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};

const PHASE: Duration = Duration::from_secs(6);
const HEARTBEAT_MS: u16 = 20;

/// Percentile of a sample (nearest rank), in whatever unit the sample is.
fn pct(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((p / 100.0 * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1]
}

#[derive(Default)]
struct Phase {
    /// |period - 20 ms| of each heartbeat, us.
    heartbeat_dev_us: Vec<f64>,
    /// SDO read round trips through the core, us.
    core_sdo_us: Vec<f64>,
    /// The same over a 309-3 session, us.
    ascii_sdo_us: Vec<f64>,
}

struct Flood {
    http_done: AtomicU64,
    ascii_done: AtomicU64,
    sse_bytes: AtomicU64,
    idle_open: AtomicU64,
}

/// SCHED_FIFO for the calling thread, where it stands for hardware of its own (a hand's
/// microcontroller) or is the instrument: the flood's generator shares this machine's 2
/// cores, where on a board the clients are other machines and the hands their own MCUs.
fn realtime(priority: u8) {
    if let Err(e) = myohand_gateway::shell::set_realtime(priority) {
        eprintln!("(SCHED_FIFO refused: {e}; figures under contention)");
    }
}

fn sim_hand(hub: &Hub, node: u8, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    let port = hub.port();
    std::thread::spawn(move || {
        realtime(60);
        let opts = myohand_sim::serve::Options::hand(node, 1000 + node as u32);
        let _ = myohand_sim::serve::run_on_bus::<_, _, myohand_bus::canbus::Port>(
            &opts,
            myohand_device::RamNvm::default(),
            port,
            None,
            stop,
        );
    })
}

/// One HTTP/1.1 request on a kept-alive connection; reads the whole answer.
/// The clients' token: every TCP listener asks for one.
const TOKEN: &str = "bench-token-1";

/// A 309-3 session to `ascii`, authenticated.
async fn ascii_session(ascii: SocketAddr) -> BufReader<tokio::net::TcpStream> {
    let mut r = BufReader::new(tokio::net::TcpStream::connect(ascii).await.unwrap());
    r.get_mut().write_all(format!("auth {TOKEN}\n").as_bytes()).await.unwrap();
    let mut line = String::new();
    r.read_line(&mut line).await.unwrap();
    assert_eq!(line, "OK\r\n", "authenticated");
    r
}

async fn http_get(r: &mut BufReader<tokio::net::TcpStream>, path: &str) -> std::io::Result<()> {
    let req = format!("GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n\r\n");
    r.get_mut().write_all(req.as_bytes()).await?;
    let mut len = 0usize;
    loop {
        let mut line = String::new();
        if r.read_line(&mut line).await? == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        if let Some(v) = line.to_ascii_lowercase().strip_prefix("content-length:") {
            len = v.trim().parse().unwrap_or(0);
        }
        if line == "\r\n" {
            break;
        }
    }
    let mut body = vec![0u8; len];
    r.read_exact(&mut body).await?;
    Ok(())
}

/// The flood, on a runtime of its own (two threads), until `stop`.
async fn flood(ascii: SocketAddr, web: SocketAddr, counts: Arc<Flood>, stop: Arc<AtomicBool>) {
    let mut tasks = vec![];
    for _ in 0..10 {
        let (c, s) = (counts.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            let mut r = BufReader::new(tokio::net::TcpStream::connect(web).await.unwrap());
            let mut tick = tokio::time::interval(Duration::from_millis(10)); // 100/s each
            while !s.load(Ordering::Relaxed) {
                tick.tick().await;
                if http_get(&mut r, "/api/nodes").await.is_err() {
                    return;
                }
                c.http_done.fetch_add(1, Ordering::Relaxed);
            }
        }));
    }
    for _ in 0..100 {
        let (c, s) = (counts.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            let mut t = tokio::net::TcpStream::connect(web).await.unwrap();
            let req = format!("GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n\r\n");
            t.write_all(req.as_bytes()).await.unwrap();
            let mut buf = vec![0u8; 16384];
            while !s.load(Ordering::Relaxed) {
                match tokio::time::timeout(Duration::from_millis(100), t.read(&mut buf)).await {
                    Ok(Ok(0)) | Ok(Err(_)) => return,
                    Ok(Ok(n)) => {
                        c.sse_bytes.fetch_add(n as u64, Ordering::Relaxed);
                    }
                    Err(_) => {}
                }
            }
        }));
    }
    for _ in 0..8 {
        let (c, s) = (counts.clone(), stop.clone());
        tasks.push(tokio::spawn(async move {
            let mut r = ascii_session(ascii).await;
            let batch: String = (1..=16).map(|i| format!("[{i}] 17 read 0x1000 0 u32\n")).collect();
            while !s.load(Ordering::Relaxed) {
                if r.get_mut().write_all(batch.as_bytes()).await.is_err() {
                    return;
                }
                for _ in 0..16 {
                    let mut line = String::new();
                    if r.read_line(&mut line).await.unwrap_or(0) == 0 {
                        return;
                    }
                    c.ascii_done.fetch_add(1, Ordering::Relaxed);
                }
            }
        }));
    }
    let mut idle = vec![];
    for i in 0..200 {
        if let Ok(t) = tokio::net::TcpStream::connect(if i % 2 == 0 { ascii } else { web }).await {
            idle.push(t);
            counts.idle_open.fetch_add(1, Ordering::Relaxed);
        }
    }
    for t in tasks {
        let _ = t.await;
    }
    drop(idle);
}

struct Run {
    idle: Phase,
    flooded: Phase,
    http_per_s: f64,
    ascii_per_s: f64,
    sse_kb_per_s: f64,
    idle_connections: u64,
    bus_load: f64,
}

fn run(isolated: bool, rt_priority: Option<u8>) -> Run {
    let hub = Hub::new(1_000_000);
    let stop_hands = Arc::new(AtomicBool::new(false));
    // The gateway's endpoint and the watcher's exist before the hands boot.
    let gw_port = hub.async_port();
    let mut watch_port = hub.port();
    let hands = [sim_hand(&hub, 16, stop_hands.clone()), sim_hand(&hub, 17, stop_hands.clone())];

    let flooding = Arc::new(AtomicBool::new(false));
    let done = Arc::new(AtomicBool::new(false));
    let heartbeats: Arc<Mutex<Vec<(u64, bool)>>> = Arc::default();
    let watcher = {
        let (hb, d, f) = (heartbeats.clone(), done.clone(), flooding.clone());
        std::thread::spawn(move || {
            while !d.load(Ordering::Relaxed) {
                if let Ok(Some(r)) = watch_port.recv(Duration::from_millis(5)) {
                    if r.frame().is_some_and(|fr| fr.id() == 0x701) {
                        hb.lock().unwrap().push((r.at_us, f.load(Ordering::Relaxed)));
                    }
                }
            }
        })
    };

    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap(); // as the daemon
    let (idle, flooded, counts) = rt.block_on(async {
        let opts = Options { heartbeat_ms: HEARTBEAT_MS, hands: vec![16, 17], rt_priority, ..Options::default() };
        let mut first = Some(gw_port);
        let h = hub.clone();
        let open = move || Ok(first.take().unwrap_or_else(|| h.async_port()));
        let gw = if isolated { Gateway::spawn(opts, open) } else { Gateway::spawn_shared(opts, open) };
        let auth = Arc::new(Auth::with_token(Token::new(TOKEN).unwrap()));
        let limits = cia309_server::Limits { max_connections: 512, ..cia309_server::Limits::default() };
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let ascii = l.local_addr().unwrap();
        tokio::spawn(cia309_server::serve_tcp(gw.clone(), l, auth.clone(), limits));
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let web = l.local_addr().unwrap();
        let app = http::router(gw.clone(), auth, vec![16, 17]);
        tokio::spawn(async move { http::serve_capped(l, app, 512).await });
        tokio::time::sleep(Duration::from_millis(800)).await; // both hands booted and started

        // The measurements, each on a thread of its own.
        let samples: Arc<Mutex<Vec<(f64, bool, bool)>>> = Arc::default(); // (us, core path, flooding)
        let probe = |core_path: bool| {
            let (gw, s, f, d) = (gw.clone(), samples.clone(), flooding.clone(), done.clone());
            std::thread::spawn(move || {
                realtime(70);
                let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
                rt.block_on(async move {
                    let mut session = if core_path { None } else { Some(ascii_session(ascii).await) };
                    let mut seq = 0u32;
                    while !d.load(Ordering::Relaxed) {
                        let t = Instant::now();
                        let ok = match &mut session {
                            None => gw.upload(16, 0x1000, 0).await.is_ok(),
                            Some(r) => {
                                seq += 1;
                                let q = format!("[{seq}] 16 read 0x1000 0 u32\n");
                                let mut line = String::new();
                                r.get_mut().write_all(q.as_bytes()).await.is_ok()
                                    && r.read_line(&mut line).await.is_ok()
                                    && !line.contains("ERROR")
                            }
                        };
                        let us = t.elapsed().as_secs_f64() * 1e6;
                        if ok {
                            s.lock().unwrap().push((us, core_path, f.load(Ordering::Relaxed)));
                        }
                        tokio::time::sleep(Duration::from_millis(20)).await;
                    }
                })
            })
        };
        let probes = [probe(true), probe(false)];
        tokio::task::spawn_blocking(|| std::thread::sleep(PHASE)).await.unwrap();

        let counts = Arc::new(Flood {
            http_done: AtomicU64::new(0),
            ascii_done: AtomicU64::new(0),
            sse_bytes: AtomicU64::new(0),
            idle_open: AtomicU64::new(0),
        });
        let stop_flood = Arc::new(AtomicBool::new(false));
        let busy0 = hub.stats().0.busy_ns;
        flooding.store(true, Ordering::Relaxed);
        let flood_thread = {
            let (c, s) = (counts.clone(), stop_flood.clone());
            std::thread::spawn(move || {
                let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
                rt.block_on(flood(ascii, web, c, s));
            })
        };
        tokio::task::spawn_blocking(|| std::thread::sleep(PHASE)).await.unwrap();
        let idle_connections = counts.idle_open.load(Ordering::Relaxed);
        let bus_load = (hub.stats().0.busy_ns - busy0) as f64 / PHASE.as_nanos() as f64;
        flooding.store(false, Ordering::Relaxed);
        done.store(true, Ordering::Relaxed);
        stop_flood.store(true, Ordering::Relaxed);
        tokio::task::spawn_blocking(move || {
            for p in probes {
                p.join().unwrap();
            }
            flood_thread.join().unwrap();
        })
        .await
        .unwrap();
        let (mut idle, mut flooded) = (Phase::default(), Phase::default());
        for &(us, core_path, fl) in samples.lock().unwrap().iter() {
            let p = if fl { &mut flooded } else { &mut idle };
            if core_path {
                p.core_sdo_us.push(us)
            } else {
                p.ascii_sdo_us.push(us)
            }
        }
        drop(gw);
        (idle, flooded, (counts, idle_connections, bus_load))
    });
    stop_hands.store(true, Ordering::Relaxed);
    watcher.join().unwrap();
    for h in hands {
        let _ = h.join();
    }
    let (mut idle, mut flooded) = (idle, flooded);
    let hb = heartbeats.lock().unwrap();
    for w in hb.windows(2) {
        let dev = ((w[1].0 - w[0].0) as f64 - HEARTBEAT_MS as f64 * 1000.0).abs();
        // A period belongs to a phase when both its ends do.
        match (w[0].1, w[1].1) {
            (false, false) => idle.heartbeat_dev_us.push(dev),
            (true, true) => flooded.heartbeat_dev_us.push(dev),
            _ => {}
        }
    }
    let (counts, idle_connections, bus_load) = counts;
    let s = PHASE.as_secs_f64();
    Run {
        idle,
        flooded,
        http_per_s: counts.http_done.load(Ordering::Relaxed) as f64 / s,
        ascii_per_s: counts.ascii_done.load(Ordering::Relaxed) as f64 / s,
        sse_kb_per_s: counts.sse_bytes.load(Ordering::Relaxed) as f64 / s / 1000.0,
        idle_connections,
        bus_load,
    }
}

fn main() {
    println!(
        "the bus core under a client flood (this machine, real time, {} s idle then {} s flooded)",
        PHASE.as_secs(),
        PHASE.as_secs()
    );
    for (name, isolated, prio) in [
        ("the core on the clients' thread (the control: how it ran before)", false, None),
        ("the core on its own thread, normal priority", true, None),
        ("the core on its own thread at SCHED_FIFO 50 (--rt-priority 50; ours on a board)", true, Some(50)),
    ] {
        let mut r = run(isolated, prio);
        println!("\n{name}");
        println!(
            "  flood achieved: {:.0} HTTP requests/s, {:.0} pipelined 309-3 reads/s, {:.0} kB/s of SSE to 100 subscribers, {} idle connections; bus load {:.0} %",
            r.http_per_s, r.ascii_per_s, r.sse_kb_per_s, r.idle_connections, r.bus_load * 100.0
        );
        println!("  {:<44} {:>22} {:>22} {:>10}", "", "idle p50 / p99 / max", "flooded p50 / p99 / max", "p99 moved");
        let row = |label: &str, a: &mut Vec<f64>, b: &mut Vec<f64>| {
            let (a50, a99, amax) = (pct(a, 50.0), pct(a, 99.0), pct(a, 100.0));
            let (b50, b99, bmax) = (pct(b, 50.0), pct(b, 99.0), pct(b, 100.0));
            println!(
                "  {label:<44} {:>22} {:>22} {:>+9.2}ms",
                format!("{:.2} / {:.2} / {:.2}", a50 / 1e3, a99 / 1e3, amax / 1e3),
                format!("{:.2} / {:.2} / {:.2}", b50 / 1e3, b99 / 1e3, bmax / 1e3),
                (b99 - a99) / 1e3
            );
        };
        row(
            &format!(
                "heartbeat |period - {HEARTBEAT_MS} ms|, ms ({} / {})",
                r.idle.heartbeat_dev_us.len(),
                r.flooded.heartbeat_dev_us.len()
            ),
            &mut r.idle.heartbeat_dev_us,
            &mut r.flooded.heartbeat_dev_us,
        );
        row(
            &format!("SDO read through the core, ms ({} / {})", r.idle.core_sdo_us.len(), r.flooded.core_sdo_us.len()),
            &mut r.idle.core_sdo_us,
            &mut r.flooded.core_sdo_us,
        );
        row(
            &format!("SDO read over 309-3, ms ({} / {})", r.idle.ascii_sdo_us.len(), r.flooded.ascii_sdo_us.len()),
            &mut r.idle.ascii_sdo_us,
            &mut r.flooded.ascii_sdo_us,
        );
    }
}
