//! Patient profiles: the format and the import/export logic live in the gateway library
//! (its configuration manager restores the same files); the CLI drives them.

pub use myohand_master::profile::*;
