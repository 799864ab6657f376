//! # myohand-gateway: the daemon of the socket electronics
//!
//! The tokio shell that drives the master library (`myohand-master`: the sans-I/O services,
//! the 309-3 codec, EDS, profiles) with frames and time, and the servers around it:
//! - [`shell`]: the bus core's thread, the clients' requests to it, the event stream;
//! - [`cia309_server`]: CiA 309-3 over TCP and a Unix socket (cocomm's syntax);
//! - [`http`]: the JSON API and its server-sent events;
//! - [`app`]: the fitting page (embedded) and its API by the dictionary's names;
//! - [`config`]: the configuration manager (approved profiles restored to a replaced hand);
//! - [`auth`]: the token, the per-peer throttle of failed attempts, the event stream's
//!   tickets, the browser's sessions, shared by the servers;
//! - [`guard`]: the HTTP listener's `Host` and `Origin` rules (DNS rebinding, CSRF);
//! - [`timer`]: the core's exact wake-ups;
//! - `sim_api` (with `--sim`): the simulated patient's endpoint.
//!
//! A frame enters from the bus (`myohand-bus`) in [`shell`], goes to the core
//! (`myohand_master::master::Core`), whose services answer through it.
#![deny(unsafe_code)]

pub mod app;
pub mod auth;
pub mod cia309_server;
pub mod config;
pub mod guard;
pub mod http;
pub mod shell;
#[cfg(feature = "sim")]
pub mod sim_api;
pub mod timer;
