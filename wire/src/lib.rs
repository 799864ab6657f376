//! # myohand-wire: what is on the bus, typed
//!
//! Every side of the bus (the firmware, the gateway, the tools, the simulator and the tests)
//! reads and writes CANopen frames through this crate, and only here are frames taken apart
//! by byte offset:
//!
//! - [`frame`]: the classic CAN data frame (11-bit identifier, 0-8 bytes), from and to any
//!   `embedded-can` frame;
//! - [`cob`]: the predefined connection set (CiA 301 7.3.5): which identifier is which
//!   service of which node;
//! - [`sdo`]: SDO requests and responses, block segments, the block CRC;
//! - [`abort`]: SDO abort codes, with their meaning in words;
//! - [`nmt`]: NMT commands, states and the error-control (heartbeat, boot-up) frame;
//! - [`emcy`]: the emergency message;
//! - [`lss`]: LSS addresses and the configuration services a slave handles itself;
//! - [`slcan`]: SLCAN (Lawicel ASCII) frame lines, for adapters and the PIL link.
//!
//! The hand's own PDOs (grip command, status) are declared with the dictionary, in
//! `myohand_od::pdo`. `canopen-rs` stays behind this crate: no type of it is in an API here.
#![no_std]
#![deny(unsafe_code)]

pub mod abort;
pub mod cob;
pub mod emcy;
pub mod frame;
pub mod lss;
pub mod nmt;
pub mod sdo;
pub mod slcan;

pub use abort::AbortCode;
pub use frame::CanFrame;
