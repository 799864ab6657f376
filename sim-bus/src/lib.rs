//! # myohand-sim: the simulated hand, and everything to run it without hardware
//!
//! - [`plant`]: the hand's physics (motor, gears, the paper's kinematics, thumb, glove,
//!   objects); [`hand`]: the firmware's node and application on that plant.
//! - [`sim`]: a deterministic runner of sans-I/O devices on the virtual bus.
//! - [`scenario`]: the scenario files (`tests/scenarios/*.toml`) and their runner.
//! - [`serve`]: the simulated hand served in real time on any bus backend.
//! - [`nvm_file`]: the hand's flash kept in a file.
//! - [`patient`]: the simulated patient's two muscle sites and the EMG they give.
//! - [`pil`]: processor-in-the-loop, the firmware on an emulated Cortex-M4F driving the plant.
//!
//! A frame reaches the simulated hand from the bus at [`hand::SimHand`]'s `Device` side,
//! which gives it to the firmware's node (`myohand_device::Node::handle_frame`); the hand's
//! frames leave through the node's `poll_transmit` onto the bus, and the application's drive
//! goes to the plant every control tick. The bus itself (backends, the virtual bus,
//! socketcand, middleware, candump) is `myohand-bus`; [`serve::Background`] runs a hand beside
//! a test, a bench or the gateway's `--sim`.
#![deny(unsafe_code)]

pub mod hand;
pub mod nvm_file;
pub mod patient;
pub mod pil;
pub mod plant;
pub mod scenario;
pub mod serve;
pub mod sim;
