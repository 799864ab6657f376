//! End-to-end test helpers: a simulated hand served in real time in a thread, and the
//! peers' paths. The suites are in `tests/`.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use myohand_device::RamNvm;
use myohand_sim::plant::PlantParams;
use myohand_sim::serve;

/// A simulated hand on a real-time virtual bus, served over socketcand on a free port.
pub struct ServedHand {
    pub port: u16,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<std::io::Result<serve::Served>>>,
}

impl ServedHand {
    pub fn start(node_id: u8) -> ServedHand {
        ServedHand::with_fault(node_id, None)
    }

    /// A served hand that resets itself after this many SDO downloads.
    pub fn with_fault(node_id: u8, reset_after_downloads: Option<u32>) -> ServedHand {
        let listener = serve::bind("127.0.0.1:0").expect("a free loopback port");
        let port = listener.local_addr().expect("bound").port();
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let opts = serve::Options {
            node_id,
            serial: 7,
            bitrate: 1_000_000,
            plant: PlantParams::default(),
            reset_after_downloads,
        };
        let thread = std::thread::spawn(move || serve::run(&opts, RamNvm::default(), listener, s));
        ServedHand { port, stop, thread: Some(thread) }
    }
}

impl Drop for ServedHand {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace").to_path_buf()
}

/// The Python interpreter with the peers installed (`tools/setup`).
pub fn python() -> String {
    std::env::var("MYOHAND_PYTHON").unwrap_or_else(|_| "python3".into())
}
