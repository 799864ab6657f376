//! `myohand-sim`: a simulated hand on a bus, in real time.
//!
//! `myohand-sim --socketcand 127.0.0.1:29536` serves the simulated bus over the socketcand
//! protocol: python-can (`interface="socketcand"`) and python-canopen then talk to the hand
//! on a machine without CAN. Ctrl-C stops cleanly; with `--nvm FILE` stored parameters
//! survive restarts.

use std::io::{ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Parser;
use myohand_device::{Node, NvmDevice, RamNvm};
use myohand_sim::bus::{EndpointId, VirtualBus};
use myohand_sim::nvm_file::FileNvm;
use myohand_sim::socketcand::{frame_text, Action, Session};

#[derive(Parser)]
#[command(name = "myohand-sim", version, about = "A simulated myohand on a virtual CAN bus, in real time")]
struct Args {
    /// Node id of the hand (1-127, or 255: unconfigured, waiting for LSS).
    #[arg(long, default_value_t = 16)]
    node_id: u8,
    /// Serve the simulated bus over socketcand (python-can's `socketcand` interface) here.
    #[arg(long, default_value = "127.0.0.1:29536")]
    socketcand: String,
    /// Non-volatile memory file: parameters stored with 0x1010 survive restarts.
    #[arg(long)]
    nvm: Option<PathBuf>,
    /// Serial number of this hand (0x1018:4).
    #[arg(long, default_value_t = 1)]
    serial: u32,
    /// Bus bit rate (bit/s).
    #[arg(long, default_value_t = 1_000_000)]
    bitrate: u32,
    /// Stop after this many seconds (0: run until Ctrl-C).
    #[arg(long, default_value_t = 0)]
    seconds: u64,
}

struct Client {
    stream: TcpStream,
    session: Session,
    ep: EndpointId,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if !(1..=127).contains(&args.node_id) && args.node_id != 0xFF {
        anyhow::bail!("--node-id must be 1-127 (or 255 for an unconfigured hand), not {}", args.node_id);
    }
    match &args.nvm {
        Some(p) => run(&args, FileNvm::open(p).with_context(|| format!("opening {}", p.display()))?),
        None => run(&args, RamNvm::default()),
    }
}

fn run<D: NvmDevice>(args: &Args, nvm: D) -> anyhow::Result<()> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")?;
    let listener =
        TcpListener::bind(&args.socketcand).with_context(|| format!("cannot listen on {}", args.socketcand))?;
    listener.set_nonblocking(true)?;
    eprintln!(
        "myohand-sim: hand node {} on a {} kbit/s virtual bus; socketcand on {} (python-can: interface='socketcand', host, port, channel='vcan0')",
        args.node_id,
        args.bitrate / 1000,
        listener.local_addr()?
    );
    let start = Instant::now();
    let now_us = || start.elapsed().as_micros() as u64;
    let mut bus = VirtualBus::new(args.bitrate);
    let hand_ep = bus.attach();
    let mut node = Node::new(args.node_id, nvm, now_us());
    node.set_serial(args.serial);
    let mut clients: Vec<Client> = Vec::new();
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::SeqCst) {
        if args.seconds > 0 && start.elapsed().as_secs() >= args.seconds {
            break;
        }
        let now = now_us();
        // New clients.
        while let Ok((stream, _)) = listener.accept() {
            stream.set_nonblocking(true)?;
            stream.set_nodelay(true)?;
            let mut c = Client { stream, session: Session::new(), ep: bus.attach() };
            let _ = c.stream.write_all(Session::greeting().as_bytes());
            clients.push(c);
        }
        // From the clients to the bus.
        let mut gone = vec![];
        for (i, c) in clients.iter_mut().enumerate() {
            loop {
                match c.stream.read(&mut buf) {
                    Ok(0) => {
                        gone.push(i);
                        break;
                    }
                    Ok(n) => {
                        let mut actions = vec![];
                        c.session.receive(&buf[..n], &mut actions);
                        for a in actions {
                            match a {
                                Action::Reply(t) => {
                                    let _ = c.stream.write_all(t.as_bytes());
                                }
                                Action::Send(f) => bus.send(c.ep, f),
                            }
                        }
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                    Err(_) => {
                        gone.push(i);
                        break;
                    }
                }
            }
        }
        for i in gone.into_iter().rev() {
            let c = clients.remove(i);
            bus.set_bus_off(c.ep, true);
        }
        // The bus, the hand, and back to the clients.
        loop {
            while let Some(f) = node.poll_transmit() {
                bus.send(hand_ep, f);
            }
            let delivered = bus.advance(now * 1000, true);
            while let Some((at_ns, f)) = bus.recv(hand_ep) {
                node.handle_frame(at_ns / 1000, &f, &mut ());
            }
            for c in clients.iter_mut() {
                while let Some((at_ns, f)) = bus.recv(c.ep) {
                    if c.session.raw() {
                        let _ = c.stream.write_all(frame_text(&f, at_ns / 1000).as_bytes());
                    }
                }
            }
            if !delivered {
                break;
            }
        }
        node.handle_timeout(now);
        while node.poll_event().is_some() {}
        while let Some(f) = node.poll_transmit() {
            bus.send(hand_ep, f);
        }
        std::thread::sleep(Duration::from_micros(200));
    }
    eprintln!("myohand-sim: stopped ({} frames on the bus, load {:.2} %)", bus.stats().frames, bus.load() * 100.0);
    Ok(())
}
