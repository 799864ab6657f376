//! # myohand-sim: the bus and the hand, without hardware
//!
//! - [`timing`]: how long a frame occupies the bus (bit stuffing included).
//! - [`bus`]: the in-process virtual bus (arbitration, broadcast, load, simulated time).
//! - [`sim`]: a deterministic runner of sans-I/O devices on the virtual bus.
//! - [`canbus`]: the bus every shell talks to ([`canbus::CanBus`], [`canbus::AsyncCanBus`]):
//!   SocketCAN, the virtual bus in real time ([`canbus::Hub`]), socketcand; middleware
//!   [`fault::Faulty`] and [`record::Recorded`].
//! - [`socketcand`]: the socketcand TCP protocol, so python-can (and python-canopen on it)
//!   reaches a simulated bus on a machine without CAN.

pub mod bus;
pub mod canbus;
pub mod candump;
pub mod fault;
pub mod hand;
pub mod nvm_file;
pub mod plant;
pub mod record;
pub mod scenario;
pub mod serve;
pub mod sim;
pub mod socketcand;
pub mod timing;
