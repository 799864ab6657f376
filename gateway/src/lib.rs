//! # myohand-gateway: the CANopen master of the modular prosthesis bus
//!
//! Sans-I/O cores, one module per service; shells (the CLI's in-process master today, the
//! tokio gateway of the gateway issue) drive them with frames and time.
//! - [`sdo_client`]: SDO client, expedited and segmented, strict on what it accepts.
//! - [`emcy`]: EMCY decoding into words.
//! - [`gateway_ascii`]: CiA 309-3 ASCII requests and answers (cocomm-compatible syntax).
//! - [`nmt_master`]: NMT master and heartbeat monitor (node table, events, auto-start).

pub mod emcy;
pub mod gateway_ascii;
pub mod nmt_master;
pub mod sdo_client;
