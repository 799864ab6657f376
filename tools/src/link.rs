//! How the CLI reaches a hand: the built-in simulated hand on the in-process bus (simulated
//! time: as fast as the CPU allows), more links with the gateway and bus issues.

use myohand_device::{CanFrame, RamNvm};
use myohand_sim::hand::SimHand;
use myohand_sim::plant::PlantParams;
use myohand_sim::sim::{Master, Sim};

/// A CAN link as the CLI's master sees it.
pub trait Link {
    fn send(&mut self, frame: CanFrame);
    /// Lets `ms` pass (simulated or real) and returns the frames received meanwhile.
    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)>;
    fn now_us(&self) -> u64;
    /// The simulated hand, when the link is the built-in one (for the demo and tests).
    fn sim_hand(&mut self) -> Option<&mut SimHand<RamNvm>> {
        None
    }
    /// Starts or stops this tool's own heartbeat (a master going silent), where it can.
    fn set_heartbeat(&mut self, _period_ms: Option<u64>) -> bool {
        false
    }
}

/// The built-in simulated hand and this tool as the master (node 1, heartbeat 100 ms).
pub struct SimLink {
    sim: Sim,
    hand: usize,
    master: usize,
    seen: usize,
}

impl SimLink {
    pub fn new(node_id: u8) -> SimLink {
        let mut sim = Sim::new(1_000_000);
        let hand = sim.add(Box::new(SimHand::new(node_id, RamNvm::default(), PlantParams::default(), 1)));
        let master = sim.add(Box::new(Master::new(1, Some(100))));
        let mut l = SimLink { sim, hand, master, seen: 0 };
        l.wait(20); // the hand boots
        l
    }

    fn master(&mut self) -> &mut Master {
        self.sim.get::<Master>(self.master).expect("the master device")
    }
}

impl Link for SimLink {
    fn send(&mut self, frame: CanFrame) {
        let now = self.sim.now_us();
        self.master().send_at(now, frame);
    }
    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        let t = self.sim.now_us() + ms * 1000;
        self.sim.run_until(t);
        let seen = self.seen;
        let m = self.master();
        let out = m.received[seen..].to_vec();
        self.seen = m.received.len();
        out
    }
    fn now_us(&self) -> u64 {
        self.sim.now_us()
    }
    fn sim_hand(&mut self) -> Option<&mut SimHand<RamNvm>> {
        self.sim.get::<SimHand<RamNvm>>(self.hand)
    }
    fn set_heartbeat(&mut self, period_ms: Option<u64>) -> bool {
        self.master().heartbeat_us = period_ms.map(|m| m * 1000);
        true
    }
}

/// This tool's heartbeat as the master (node 1, operational) on a real-time link.
struct Heartbeat {
    period_ms: Option<u64>,
    next_us: u64,
}

impl Heartbeat {
    fn every_ms(ms: u64) -> Heartbeat {
        Heartbeat { period_ms: Some(ms), next_us: 0 }
    }
    /// True when one is due at `now_us` (and schedules the next).
    fn due(&mut self, now_us: u64) -> bool {
        match self.period_ms {
            Some(p) if now_us >= self.next_us => {
                self.next_us = now_us + p * 1000;
                true
            }
            _ => false,
        }
    }
    fn frame() -> CanFrame {
        CanFrame::new(0x701, &[0x05]).expect("a valid heartbeat frame")
    }
}

/// A real-time link to a socketcand server (`myohand-sim --socketcand`, or socketcand itself
/// on a Linux box with a CAN interface); this tool is node 1 and sends its heartbeat.
pub struct SocketcandLink {
    stream: std::net::TcpStream,
    buf: String,
    start: std::time::Instant,
    heartbeat: Heartbeat,
}

impl SocketcandLink {
    pub fn connect(addr: &str, channel: &str) -> anyhow::Result<SocketcandLink> {
        use std::io::{Read, Write};
        use std::time::Duration;
        let stream = std::net::TcpStream::connect(addr).map_err(|e| {
            anyhow::anyhow!("cannot reach socketcand at {addr}: {e} (is `myohand-sim --socketcand {addr}` running?)")
        })?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(Duration::from_secs(2)))?;
        let mut s = SocketcandLink {
            stream,
            buf: String::new(),
            start: std::time::Instant::now(),
            heartbeat: Heartbeat::every_ms(100),
        };
        let expect = |s: &mut SocketcandLink, what: &str| -> anyhow::Result<()> {
            let mut b = [0u8; 256];
            let n = s.stream.read(&mut b)?;
            let got = String::from_utf8_lossy(&b[..n]).to_string();
            if !got.contains(what) {
                anyhow::bail!("socketcand at {addr} said `{got}`, expected `{what}`");
            }
            Ok(())
        };
        expect(&mut s, "< hi >")?;
        s.stream.write_all(format!("< open {channel} >").as_bytes())?;
        expect(&mut s, "< ok >")?;
        s.stream.write_all(b"< rawmode >")?;
        expect(&mut s, "< ok >")?;
        s.stream.set_nonblocking(true)?;
        Ok(s)
    }

    fn write(&mut self, frame: &CanFrame) {
        use std::io::Write;
        let bytes: Vec<String> = frame.data().iter().map(|b| format!("{b:x}")).collect();
        let _ = self
            .stream
            .write_all(format!("< send {:03X} {:X} {} >", frame.id(), frame.len(), bytes.join(" ")).as_bytes());
    }
}

impl Link for SocketcandLink {
    fn send(&mut self, frame: CanFrame) {
        self.write(&frame);
    }

    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        use std::io::Read;
        let end = self.now_us() + ms * 1000;
        let mut out = Vec::new();
        loop {
            if self.heartbeat.due(self.now_us()) {
                self.write(&Heartbeat::frame());
            }
            let mut b = [0u8; 4096];
            match self.stream.read(&mut b) {
                Ok(n) if n > 0 => self.buf.push_str(&String::from_utf8_lossy(&b[..n])),
                _ => std::thread::sleep(std::time::Duration::from_micros(200)),
            }
            while let (Some(a), Some(z)) = (self.buf.find('<'), self.buf.find('>')) {
                if z < a {
                    self.buf.drain(..=z);
                    continue;
                }
                let msg: String = self.buf[a + 1..z].to_string();
                self.buf.drain(..=z);
                let w: Vec<&str> = msg.split_whitespace().collect();
                if let ["frame", id, _t, rest @ ..] = w.as_slice() {
                    let hex = rest.concat();
                    let data: Option<Vec<u8>> =
                        (0..hex.len() / 2).map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok()).collect();
                    if let (Ok(id), Some(d)) = (u16::from_str_radix(id, 16), data) {
                        if let Some(f) = CanFrame::new(id, &d) {
                            out.push((self.now_us(), f));
                        }
                    }
                }
            }
            if self.now_us() >= end {
                return out;
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }

    fn set_heartbeat(&mut self, period_ms: Option<u64>) -> bool {
        self.heartbeat.period_ms = period_ms;
        true
    }
}

/// A real-time SocketCAN link (can0, vcan0); this tool is node 1 and sends its heartbeat.
pub struct SocketCanLink {
    sock: socketcan::CanSocket,
    start: std::time::Instant,
    heartbeat: Heartbeat,
}

impl SocketCanLink {
    pub fn open(iface: &str) -> anyhow::Result<SocketCanLink> {
        use socketcan::Socket;
        let sock = socketcan::CanSocket::open(iface).map_err(|e| {
            anyhow::anyhow!(
                "cannot open SocketCAN {iface}: {e} (is it up? on a machine without CAN: tools/vcan-vm -- myohand ...)"
            )
        })?;
        sock.set_nonblocking(true)?;
        Ok(SocketCanLink { sock, start: std::time::Instant::now(), heartbeat: Heartbeat::every_ms(100) })
    }

    fn write(&self, f: &CanFrame) {
        use socketcan::Socket;
        if let Some(sf) = f.to_frame::<socketcan::CanFrame>() {
            // A full transmit queue drops the frame; the SDO client's timeout reports it.
            let _ = self.sock.write_frame(&sf);
        }
    }
}

impl Link for SocketCanLink {
    fn send(&mut self, frame: CanFrame) {
        self.write(&frame);
    }

    fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        use socketcan::Socket;
        let end = self.now_us() + ms * 1000;
        let mut out = Vec::new();
        loop {
            if self.heartbeat.due(self.now_us()) {
                self.write(&Heartbeat::frame());
            }
            match self.sock.read_frame() {
                Ok(f) => {
                    if let Some(cf) = CanFrame::from_frame(&f) {
                        out.push((self.now_us(), cf));
                    }
                }
                Err(_) => std::thread::sleep(std::time::Duration::from_micros(100)),
            }
            if self.now_us() >= end {
                return out;
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }

    fn set_heartbeat(&mut self, period_ms: Option<u64>) -> bool {
        self.heartbeat.period_ms = period_ms;
        true
    }
}
