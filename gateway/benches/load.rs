//! The gateway under a fully loaded bus, on this machine (the vcan figures come from the VM,
//! `tools/bench-vcan`): 1 Mbit/s worth of PDOs (8,000 frames/s) for 5 s through the
//! real-time hub into the running gateway (tokio shell and core), every frame decoded into
//! named signals and serialized to JSON for a stream subscriber, as the SSE endpoint does.
//! Prints the gateway's share of one core beside the goal (5 %), and the core alone per frame.

use std::time::{Duration, Instant};

use myohand_bus::canbus::{CanBus, Hub};
use myohand_gateway::shell::{Gateway, GwEvent, Options};
use myohand_master::master::Core;
use myohand_wire::CanFrame;

/// CPU time (s) of this process, and of the calling thread.
fn cpu_s(path: &str) -> f64 {
    let s = std::fs::read_to_string(path).unwrap_or_default();
    let f: Vec<&str> = s.rsplit_once(')').map(|(_, r)| r).unwrap_or("").split_whitespace().collect();
    let t = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (t(11) + t(12)) / 100.0
}

fn frame(i: u64) -> CanFrame {
    let b = (i as u16).to_le_bytes();
    CanFrame::new(0x191, &[2, 1, b[0], b[1], 0xC2, 0x01, 0, 0]).unwrap()
}

fn main() {
    // The core alone: decode + event, per frame.
    let mut core = Core::new(1);
    core.pdo.add_hand(17);
    let n = 2_000_000u64;
    let t = Instant::now();
    for i in 0..n {
        core.handle_frame(i, &frame(i));
        while let Some(e) = core.poll_event() {
            std::hint::black_box(e);
        }
    }
    let per_frame_ns = t.elapsed().as_nanos() as f64 / n as f64;

    // The whole gateway in real time.
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap(); // as the daemon
    rt.block_on(async {
        let hub = Hub::new(1_000_000);
        let h = hub.clone();
        let gw = Gateway::spawn(Options { hands: vec![17], ..Options::default() }, move || Ok(h.async_port()));
        let mut rx = gw.subscribe();
        let streamed = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let s2 = streamed.clone();
        tokio::spawn(async move {
            loop {
                match rx.recv().await {
                    Ok(e) => {
                        // What the SSE endpoint does with each event.
                        std::hint::black_box(serde_json::to_string(&*e).unwrap());
                        if matches!(*e, GwEvent::Pdo { .. }) {
                            s2.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        }
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => {}
                    Err(_) => return,
                }
            }
        });
        tokio::time::sleep(Duration::from_millis(200)).await;
        let before = gw.stats().await.unwrap().core.pdos;
        let c0 = cpu_s("/proc/self/stat");
        let (wall, generator_cpu, sent) = tokio::task::spawn_blocking(move || {
            let mut p = hub.port();
            let g0 = cpu_s("/proc/thread-self/stat");
            let t = Instant::now();
            let mut i = 0u64;
            for ms in 0..5000u64 {
                for _ in 0..8 {
                    p.send(&frame(i)).unwrap();
                    i += 1;
                }
                if let Some(d) = (t + Duration::from_millis(ms + 1)).checked_duration_since(Instant::now()) {
                    std::thread::sleep(d);
                }
            }
            (t.elapsed(), cpu_s("/proc/thread-self/stat") - g0, i)
        })
        .await
        .unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        let cpu = cpu_s("/proc/self/stat") - c0 - generator_cpu;
        let decoded = gw.stats().await.unwrap().core.pdos - before;
        let share = cpu / wall.as_secs_f64() * 100.0;
        let rate = sent as f64 / wall.as_secs_f64();
        println!("gateway under load (this machine, real time, 5 s)");
        println!("  frames offered           {sent} ({rate:.0} frames/s, 1 Mbit/s of 8-byte PDOs is ~8,000)");
        println!("  decoded / streamed       {decoded} / {}", streamed.load(std::sync::atomic::Ordering::Relaxed));
        println!("  share of one core        {share:.1} %  (goal 5 %: {:.1}x under it)", 5.0 / share.max(1e-9));
        println!(
            "  core alone, per frame    {per_frame_ns:.0} ns = {:.2} % of a core at 8,000 frames/s",
            per_frame_ns * 8000.0 / 1e7
        );
    });
}
