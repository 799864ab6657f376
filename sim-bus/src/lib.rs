//! # myohand-sim: the simulated hand, and everything to run it without hardware
//!
//! - [`plant`]: the hand's physics (motor, gears, the paper's kinematics, thumb, glove,
//!   objects); [`hand`]: the firmware's node and application on that plant.
//! - [`sim`]: a deterministic runner of sans-I/O devices on the virtual bus.
//! - [`scenario`]: the scenario files (`tests/scenarios/*.toml`) and their runner.
//! - [`serve`]: the simulated hand served in real time on any bus backend.
//! - [`nvm_file`]: the hand's flash kept in a file.
//!
//! The bus itself (backends, the virtual bus, socketcand, middleware, candump) is
//! `myohand-bus`.
#![deny(unsafe_code)]

pub mod hand;
pub mod nvm_file;
pub mod plant;
pub mod scenario;
pub mod serve;
pub mod sim;
