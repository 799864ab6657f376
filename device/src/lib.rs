//! # myohand-device: the hand's firmware, sans-I/O
//!
//! A CANopen (CiA 301) node whose frames are built and read by `myohand-wire`'s typed
//! codecs (SDO, NMT, heartbeat, EMCY; `canopen-rs` behind them, and for LSS), right where
//! `canopen-rs` is wrong (the regression tests marked "canopen-rs bug N" in `tests/sdo.rs`,
//! `tests/pdo_store_emcy.rs` and `tests/nmt_heartbeat.rs`). One module per service, as the
//! specification numbers them; each owns its state and returns what it needs done:
//!
//! - [`node`]: the composition: the dispatch of frames and time to the services below, the
//!   write pipeline every SDO and RPDO write goes through, the transmit and event queues.
//! - [`nmt`]: NMT slave (7.2.8.2): the commands addressed to the node, the states.
//! - [`heartbeat`]: producer 0x1017, consumers 0x1016, the error behaviour 0x1029 (7.2.8.3).
//! - [`sdo`]: SDO server, expedited, segmented, block (7.2.4).
//! - [`pdo`]: mapping and its checks, and the runtime: transmission types, SYNC, RPDO
//!   reception and timeout (7.2.2, 7.2.5).
//! - [`emcy`]: emergency producer, error register 0x1001, history 0x1003 (7.2.7).
//! - [`lss`]: LSS slave (CiA 305, around `canopen-rs`), configuration services only in the
//!   configuration state; [`bit_timing`]: its bit-rate table.
//! - [`storage`]: power-loss-safe two-bank parameter records on [`flash`] (NOR pages), and
//!   0x1010/0x1011 ([`storage::parameters`]).
//! - [`access_key`]: the prosthetist's key (0x2F00) behind which the fitting is locked.
//! - [`hand`]: the hand application (grip, force, stall, thermal, battery, EMG, watchdog,
//!   usage statistics 0x2700), kept apart from the CANopen services it runs on.
//! - [`pil`]: the processor-in-the-loop link to a host plant (the PIL image, `myohand-pil`);
//!   [`budget`]: the budget workloads both machines run.
//! - [`values`]: the dictionary's values, derived from `myohand-od`.
//! - [`clock`]: the control loop's time base from a free-running tick counter (no tick lost
//!   when the loop runs late, none across the counter's wrap).
//! - [`frame`], [`abort`]: CAN frames and SDO abort codes, from `myohand-wire`, the typed
//!   wire layer every frame here is built and read with.
//!
//! Data flows one way: bus -> [`Node::handle_frame`] -> the service -> [`Node::poll_transmit`]
//! and [`Node::poll_event`]. Time comes in as `now_us` ([`Node::handle_timeout`]); nothing
//! here reads a clock or allocates.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(unsafe_code)]

pub mod access_key;
pub mod bit_timing;
pub mod budget;
pub mod clock;
pub mod emcy;
pub mod flash;
pub mod hand;
pub mod heartbeat;
pub mod lss;
pub mod nmt;
pub mod node;
pub mod pdo;
pub mod pil;
pub mod sdo;
pub mod storage;
pub mod values;

pub use myohand_wire::{abort, frame, AbortCode, CanFrame};
pub use node::{Event, Hooks, Node, Origin};
pub use storage::{NvmDevice, RamNvm};
