//! End-to-end test helpers: a simulated hand served in real time in a thread, and the
//! peers' paths. The suites are in `tests/`.
#![deny(unsafe_code)]

use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

use myohand_sim::serve;

/// A simulated hand on a real-time virtual bus, served over socketcand on a free port.
pub struct ServedHand {
    pub port: u16,
    /// The simulated patient on its EMG inputs (at rest until asked).
    pub patient: myohand_sim::patient::Remote,
    _hand: serve::Background,
}

impl ServedHand {
    pub fn start(node_id: u8) -> ServedHand {
        ServedHand::with_fault(node_id, None)
    }

    /// A served hand that resets itself after this many SDO downloads.
    pub fn with_fault(node_id: u8, reset_after_downloads: Option<u32>) -> ServedHand {
        let listener = serve::bind("127.0.0.1:0").expect("a free loopback port");
        let port = listener.local_addr().expect("bound").port();
        let patient = myohand_sim::patient::Remote::default();
        let opts = serve::Options {
            reset_after_downloads,
            patient: Some(patient.clone()),
            ..serve::Options::hand(node_id, 7)
        };
        ServedHand { port, patient, _hand: serve::Background::on_socketcand(opts, listener) }
    }
}

/// A simulated hand behind an SLCAN adapter on a pty (as `myohand-sim --slcan pty`): the
/// host opens `path` (python-can's `slcan` interface, `myohand --slcan`).
pub struct SlcanHand {
    pub path: String,
    _hand: serve::Background,
}

impl SlcanHand {
    pub fn start(node_id: u8) -> SlcanHand {
        let bus = myohand_bus::slcan::AdapterBus::pty().expect("a pty");
        let path = bus.slave_path.clone().expect("a pty has a path");
        SlcanHand { path, _hand: serve::Background::on_bus(serve::Options::hand(node_id, 7), bus) }
    }
}

/// The firmware itself on the emulated Cortex-M4F (`myohand-pil` in qemu-system-arm, the
/// plant here in lock-step) behind an SLCAN adapter on a pty: python-can's `slcan`
/// interface and `myohand --slcan PATH` reach it through the bridge. Stopped when dropped.
pub struct PilSlcanHand {
    pub path: String,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<JoinHandle<Option<String>>>,
}

impl PilSlcanHand {
    pub fn start() -> PilSlcanHand {
        let image = myohand_sim::pil::default_image();
        let mut hand =
            myohand_sim::pil::PilHand::start(&image, Default::default(), 7).unwrap_or_else(|e| panic!("{e}"));
        let bus = myohand_bus::slcan::AdapterBus::pty().expect("a pty");
        let path = bus.slave_path.clone().expect("a pty has a path");
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::spawn(move || {
            let r = serve::run_pil(&mut hand, bus, s);
            hand.failure.clone().or_else(|| r.err().map(|e| e.to_string()))
        });
        PilSlcanHand { path, stop, thread: Some(thread) }
    }

    /// Stops the bridge: the target's failure, if it had one.
    pub fn stop(mut self) -> Option<String> {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        self.thread.take().and_then(|t| t.join().expect("the bridge's thread"))
    }
}

impl Drop for PilSlcanHand {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A simulated hand behind an in-process `myohand-gateway` (its tokio shell on the
/// real-time hub), with the CiA 309-3 interface on a free port.
pub struct ServedGateway {
    pub port: u16,
    /// The simulated patient on the hand's EMG inputs (at rest until asked).
    pub patient: myohand_sim::patient::Remote,
    hand: Option<serve::Background>,
    shell: Option<(JoinHandle<()>, tokio::sync::oneshot::Sender<()>)>,
    token_file: Option<std::path::PathBuf>,
}

impl ServedGateway {
    pub fn start(token: Option<&str>, reset_after_downloads: Option<u32>) -> ServedGateway {
        let hub = myohand_bus::canbus::Hub::new(1_000_000);
        let patient = myohand_sim::patient::Remote::default();
        let opts =
            serve::Options { reset_after_downloads, patient: Some(patient.clone()), ..serve::Options::hand(16, 7) };
        // The gateway's endpoint is on the bus before the hand boots: it hears the boot-up
        // (attached later, under load, it missed it and knew no state until a heartbeat).
        let first_port = std::sync::Mutex::new(Some(hub.async_port()));
        let hand = serve::Background::on_bus(opts, hub.port());
        let listener = std::net::TcpListener::bind("127.0.0.1:0").expect("a free loopback port");
        let port = listener.local_addr().expect("bound").port();
        listener.set_nonblocking(true).expect("nonblocking");
        // As the daemon does: the token given, else one of its own in the user's token file
        // (which the CLI finds by itself; removed when dropped).
        let (token, token_file) = match token {
            Some(t) => (t.to_string(), None),
            None => {
                let (t, path) = myohand_master::token_file::create(port).expect("the token file");
                (t, Some(path))
            }
        };
        let auth = std::sync::Arc::new(myohand_gateway::auth::Auth::with_token(
            myohand_gateway::auth::Token::new(&token).expect("a valid token"),
        ));
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let shell = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("a runtime");
            rt.block_on(async move {
                let h = hub.clone();
                let gw =
                    myohand_gateway::shell::Gateway::spawn(myohand_gateway::shell::Options::default(), move || {
                        Ok(first_port.lock().expect("port").take().unwrap_or_else(|| h.async_port()))
                    });
                let l = tokio::net::TcpListener::from_std(listener).expect("tokio listener");
                tokio::spawn(myohand_gateway::cia309_server::serve_tcp(
                    gw,
                    l,
                    auth,
                    myohand_gateway::cia309_server::Limits::default(),
                ));
                let _ = rx.await;
            });
        });
        // Let the hand boot and the gateway start it.
        std::thread::sleep(std::time::Duration::from_millis(300));
        ServedGateway { port, patient, hand: Some(hand), shell: Some((shell, tx)), token_file }
    }
}

impl Drop for ServedGateway {
    fn drop(&mut self) {
        // The hand first (its thread joined), then the gateway's shell.
        drop(self.hand.take());
        if let Some((t, tx)) = self.shell.take() {
            let _ = tx.send(());
            let _ = t.join();
        }
        if let Some(f) = &self.token_file {
            let _ = std::fs::remove_file(f);
        }
    }
}

/// A child process, killed and reaped when dropped (the vcan checks' peers).
pub struct Proc(pub std::process::Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// An environment variable (a binary's path set by the test command), or a default.
pub fn env_or(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("workspace").to_path_buf()
}

/// The Python interpreter with the peers installed: `MYOHAND_PYTHON`, else `tools/python`,
/// which runs the virtual environment `tools/setup --tests` makes under `target/py`.
pub fn python() -> String {
    std::env::var("MYOHAND_PYTHON").unwrap_or_else(|_| root().join("tools/python").display().to_string())
}

/// The floor of a request over a socket between two processes: a process that answers each
/// line with the line, doing nothing else (blocking reads, no runtime, no parsing).
pub fn echo<S: std::io::Read + std::io::Write>(s: S) {
    use std::io::BufRead;
    let mut r = std::io::BufReader::new(s);
    let mut line = Vec::new();
    while r.read_until(b'\n', &mut line).map(|n| n > 0).unwrap_or(false) {
        if r.get_mut().write_all(&line).is_err() {
            return;
        }
        line.clear();
    }
}

/// The stack's SDO client (the gateway core's, the CLI's) on a bus endpoint of its own, reading
/// 0x1018:4 (the serial) of a node: the direct read the benchmarks' floors are made of.
pub struct SdoReader<B: myohand_bus::canbus::CanBus> {
    pub bus: B,
    serial: u32,
}

impl<B: myohand_bus::canbus::CanBus> SdoReader<B> {
    /// Reads on `bus`, expecting `serial` from every node.
    pub fn new(bus: B, serial: u32) -> Self {
        SdoReader { bus, serial }
    }

    /// One read of `node`'s 0x1018:4, timed from the request to the answer.
    pub fn read(&mut self, node: u8) -> std::time::Duration {
        use myohand_device::CanFrame;
        use myohand_master::sdo_client::{SdoClient, Step};
        let mut sdo = SdoClient::new(node);
        let (req, resp) = (myohand_wire::cob::sdo_rx(node), myohand_wire::cob::sdo_tx(node));
        let t = std::time::Instant::now();
        let first = sdo.upload(self.bus.now_us(), 0x1018, 4);
        self.bus.send(&CanFrame::full(req, first)).unwrap();
        loop {
            let r = self.bus.recv(std::time::Duration::from_secs(1)).unwrap().expect("an answer");
            let Some(f) = r.frame().filter(|f| f.id() == resp) else { continue };
            match sdo.handle_response(self.bus.now_us(), f.data()) {
                Step::Done(Ok(v), _) => {
                    assert_eq!(v, self.serial.to_le_bytes(), "node {node}'s serial");
                    return t.elapsed();
                }
                Step::Send(next) => self.bus.send(&CanFrame::full(req, next)).unwrap(),
                other => panic!("{other:?}"),
            }
        }
    }
}

/// Runs a binary (the `myohand` CLI) with `before` (its connection) and `args`, the factory
/// access key in its environment: success, standard output, standard error.
pub fn run_cli(bin: &str, before: &[&str], args: &[&str]) -> (bool, String, String) {
    let o = std::process::Command::new(bin)
        .args(before)
        .args(args)
        .env("MYOHAND_KEY", "0x4D594F48")
        .output()
        .expect("the binary runs");
    (o.status.success(), String::from_utf8_lossy(&o.stdout).into(), String::from_utf8_lossy(&o.stderr).into())
}

/// The (close, open) levels of `myohand fit`'s lines in a pipe (`  1.23 s  close  425  open
/// 22  command ...`).
pub fn fit_levels(out: &str) -> Vec<(u16, u16)> {
    out.lines()
        .filter_map(|l| {
            let w: Vec<&str> = l.split_whitespace().collect();
            match w.as_slice() {
                [_, "s", "close", c, "open", o, "command", ..] => Some((c.parse().ok()?, o.parse().ok()?)),
                _ => None,
            }
        })
        .collect()
}

/// A command on a real pseudo-terminal (util-linux `script`), 30 rows by 100 columns: what
/// it draws, keys sent to it, its end. For the full-screen tools (ratatui moves the cursor
/// over blanks: look for words, not phrases, in what it draws).
pub struct Pty {
    child: std::process::Child,
    rx: std::sync::mpsc::Receiver<Vec<u8>>,
    pub seen: Vec<u8>,
}

impl Pty {
    pub fn spawn(command: &str, env: &[(&str, &str)]) -> Pty {
        use std::io::Read;
        let cmd = format!("stty rows 30 cols 100; exec {command}");
        let mut child = std::process::Command::new("script")
            .args(["-qefc", &cmd, "/dev/null"])
            .env("TERM", "xterm-256color")
            .envs(env.iter().copied())
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("util-linux `script` (bsdutils)");
        let mut out = child.stdout.take().expect("piped");
        let (tx, rx) = std::sync::mpsc::channel::<Vec<u8>>();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = out.read(&mut buf) {
                if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                    break;
                }
            }
        });
        Pty { child, rx, seen: Vec::new() }
    }

    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.seen).to_string()
    }

    /// Waits until what was drawn since `from` (a byte offset into `seen`) holds every word.
    pub fn wait_for(&mut self, from: usize, words: &[&str], secs: u64) {
        let end = std::time::Instant::now() + std::time::Duration::from_secs(secs);
        loop {
            let since = String::from_utf8_lossy(&self.seen[from.min(self.seen.len())..]).to_string();
            if words.iter().all(|w| since.contains(w)) {
                return;
            }
            assert!(std::time::Instant::now() < end, "never drew {words:?}:\n{since}");
            if let Ok(b) = self.rx.recv_timeout(std::time::Duration::from_millis(100)) {
                self.seen.extend(b);
            }
        }
    }

    pub fn send(&mut self, keys: &[u8]) {
        use std::io::Write;
        self.child.stdin.as_mut().expect("piped").write_all(keys).expect("the terminal takes keys");
    }

    /// Waits for the command's end (within `secs`), then for the rest of what it drew.
    pub fn wait_exit(&mut self, secs: u64) -> std::process::ExitStatus {
        let end = std::time::Instant::now() + std::time::Duration::from_secs(secs);
        let status = loop {
            if let Some(s) = self.child.try_wait().expect("waiting") {
                break s;
            }
            assert!(std::time::Instant::now() < end, "it did not end:\n{}", self.text());
            std::thread::sleep(std::time::Duration::from_millis(50));
        };
        while let Ok(b) = self.rx.recv_timeout(std::time::Duration::from_millis(300)) {
            self.seen.extend(b);
        }
        status
    }
}

impl Drop for Pty {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
