//! # myohand-master: the CANopen master, as a library
//!
//! Sans-I/O cores, one module per service, driven by frames and time; no clock, socket or
//! thread here (the daemon, `myohand-gateway`, and the CLI, `myohand`, bring those):
//! - [`sdo_client`]: SDO client, expedited, segmented and block, strict on what it accepts.
//! - [`nmt_master`]: NMT master and heartbeat monitor (node table, events, auto-start).
//! - [`lss`]: LSS master (one channel, Fastscan that fails cleanly).
//! - [`pdo`]: PDOs decoded into named signals (the hand's by `od/`, others' by [`eds`]).
//! - [`emcy`]: EMCY decoding into words.
//! - [`bench`]: the hand's bench tests (closing time, grip force), sans-I/O.
//! - [`budget`]: the clients' share of the bus, fair by node.
//! - [`master`]: all of them behind one [`master::Core`] (per-node SDO queues, EMCY log,
//!   events): a frame enters at `Core::handle_frame`, which hands it to its service by
//!   identifier (`myohand_wire::cob::classify`); frames leave at `Core::poll_transmit`.
//! - [`cia309`]: CiA 309-3 ASCII requests and answers (cocomm-compatible syntax);
//!   [`cia309_client`]: a blocking client of a 309-3 gateway.
//! - [`dictionary`]: entries as rows with names, units, limits and defaults.
//! - [`fitting`]: the guided EMG calibration and training, sans-I/O.
//! - [`od_client`], [`profile`]: dictionary entries by SDO, patient profiles (export, diff,
//!   all-or-nothing import), shared by the CLI and the daemon's configuration manager.
//! - [`token_file`]: where a gateway's own token is kept for its user's tools.
#![deny(unsafe_code)]

pub mod bench;
pub mod budget;
pub mod cia309;
pub mod cia309_client;
pub mod dictionary;
pub mod eds;
pub mod emcy;
pub mod fitting;
pub mod lss;
pub mod master;
pub mod nmt_master;
pub mod od_client;
pub mod pdo;
pub mod profile;
pub mod sdo_client;
pub mod token_file;
