//! # myohand-gateway: the CANopen master of the modular prosthesis bus
//!
//! Sans-I/O cores, one module per service, and the tokio shell of `myohand-gateway`
//! ([`shell`], [`ascii_server`], [`http`], [`config`]) that drives them with frames and time.
//! - [`sdo_client`]: SDO client, expedited and segmented, strict on what it accepts.
//! - [`emcy`]: EMCY decoding into words.
//! - [`gateway_ascii`]: CiA 309-3 ASCII requests and answers (cocomm-compatible syntax).
//! - [`nmt_master`]: NMT master and heartbeat monitor (node table, events, auto-start).
//! - [`pdo`]: PDOs decoded into named signals (the hand's by `od/`, others' by [`eds`]).
//! - [`od_client`], [`profile`]: dictionary entries by SDO, patient profiles (export, diff,
//!   all-or-nothing import), shared by the CLI and the gateway's configuration manager.
//! - [`lss`]: LSS master (one channel, Fastscan that fails cleanly).
//! - [`master`]: all of them behind one core (per-node SDO queues, EMCY log, events).
//! - [`auth`]: the token, the per-peer throttle of failed attempts, the event stream's
//!   tickets, shared by the servers.
#![deny(unsafe_code)]

pub mod ascii_client;
pub mod ascii_server;
pub mod auth;
pub mod budget;
pub mod config;
pub mod eds;
pub mod emcy;
pub mod gateway_ascii;
pub mod http;
pub mod lss;
pub mod master;
pub mod nmt_master;
pub mod od_client;
pub mod pdo;
pub mod profile;
pub mod sdo_client;
pub mod shell;
pub mod timer;
