//! # myohand-bus: the CAN bus every shell talks to
//!
//! The gateway daemon, the CLI and the simulator reach the bus through these, and nothing
//! here knows a hand: a frame enters through a backend's `recv` and leaves through its
//! `send`.
//!
//! - [`canbus`]: the traits ([`canbus::CanBus`], blocking; [`canbus::AsyncCanBus`], tokio)
//!   and the backends: SocketCAN, the virtual bus in real time ([`canbus::Hub`]), the
//!   [`socketcand`] client, and reconnection.
//! - [`virtual_bus`]: the in-process bus itself (arbitration, broadcast, load, simulated
//!   time), with [`timing`]: how long a frame occupies the bus (bit stuffing included).
//! - [`socketcand`]: the socketcand TCP protocol (raw mode), client and server, so python-can
//!   reaches a bus on a machine without CAN.
//! - Middleware over any backend: [`fault::Faulty`] (drop, corrupt, duplicate, delay,
//!   bus-off; seeded) and [`record::Recorded`] (a `candump -l` log of both directions).
//! - [`slcan`]: SLCAN (Lawicel ASCII), what USB-CAN adapters and python-can's `slcan`
//!   speak: the adapter's and the host's sides, and the host's side as a bus over a serial
//!   device, a pty or TCP.
//! - [`candump`]: the `candump -l` log format, read and written.
#![deny(unsafe_code)]

pub mod canbus;
pub mod candump;
pub mod fault;
pub mod record;
pub mod slcan;
pub mod socketcand;
pub mod timing;
pub mod virtual_bus;

pub use myohand_wire::CanFrame;
