//! # myohand-device: the hand's firmware, sans-I/O
//!
//! A CANopen (CiA 301) node built around `canopen-rs`'s codecs, right where that crate is
//! wrong (see the regression tests in `tests/canopen_rs_regressions.rs`). One module per
//! service, as the specification numbers them:
//!
//! - [`hand`]: the hand application (grip, force, stall, thermal, battery, EMG, watchdog),
//!   kept apart from the CANopen services it runs on.
//! - [`node`]: composition and NMT (7.2.8.2), write pipeline, store/restore (0x1010/0x1011),
//!   access key (0x2F00).
//! - [`lss`]: LSS slave (CiA 305, around `canopen-rs`), configuration services only in the
//!   configuration state, the store behind the access key.
//! - [`sdo`]: SDO server, expedited, segmented, block (7.2.4).
//! - [`heartbeat`]: producer 0x1017 and consumer 0x1016 (7.2.8.3).
//! - [`pdo`]: mapping, transmission types, RPDO timeout (7.2.2).
//! - [`emcy`]: emergency producer, error register, history (7.2.7).
//! - [`storage`]: power-loss-safe two-bank parameter records; [`flash`]: on NOR flash pages.
//! - [`values`]: the dictionary's values, derived from `myohand-od`.
//! - [`frame`], [`abort`]: CAN frames (via `embedded-can`) and SDO abort codes.
//!
//! Data flows one way: bus -> [`Node::handle_frame`] -> state machines -> [`Node::poll_transmit`]
//! and [`Node::poll_event`]. Time comes in as `now_us` ([`Node::handle_timeout`]); nothing
//! here reads a clock or allocates.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(unsafe_code)]

pub mod abort;
pub mod bit_timing;
pub mod emcy;
pub mod flash;
pub mod frame;
pub mod hand;
pub mod heartbeat;
pub mod lss;
pub mod node;
pub mod pdo;
pub mod sdo;
pub mod storage;
pub mod values;

pub use abort::AbortCode;
pub use frame::CanFrame;
pub use node::{Event, Hooks, Node, Origin};
pub use storage::{NvmDevice, RamNvm};
