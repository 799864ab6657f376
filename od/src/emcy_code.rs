//! The EMCY error codes of the hand's faults (CiA 301 table 21 classes), declared once for
//! the firmware that raises them and the tools that name them.

/// Motor blocked (stall).
pub const STALL: u16 = 0x7121;
/// Device temperature (rotor, stator or their difference over the limit).
pub const TEMPERATURE: u16 = 0x4210;
/// Supply undervoltage.
pub const UNDERVOLTAGE: u16 = 0x3100;
/// Sensor: the finger position implausible.
pub const SENSOR: u16 = 0x7300;
/// Sensor: the motor current implausible.
pub const CURRENT_SENSOR: u16 = 0x7310;
/// Sensor: the battery voltage implausible.
pub const BATTERY_SENSOR: u16 = 0x7320;
/// Sensor: the thumb position implausible.
pub const THUMB_SENSOR: u16 = 0x7330;
/// Sensor: the temperature implausible.
pub const TEMPERATURE_SENSOR: u16 = 0x7340;
/// Sensor: an EMG electrode off the skin (its channel saturated).
pub const EMG_SENSOR: u16 = 0x7350;
/// Device hardware: the over-current trip did not fire on its test pulse (`trip_test`).
pub const TRIP_TEST: u16 = 0x5010;
/// Manufacturer: no command within the command timeout while moving.
pub const COMMAND_TIMEOUT: u16 = 0xFF01;
/// Manufacturer: closing refused, the thumb is between its positions.
pub const THUMB_INVALID: u16 = 0xFF02;
/// Manufacturer: the thumb left the lateral position while gripping.
pub const THUMB_SNAPPED: u16 = 0xFF03;
/// Manufacturer: wrong access keys in a row: each further try waits longer, up to a
/// ceiling (a brute force over the bus); cleared by the right key. Its data: the count.
pub const ACCESS_THROTTLED: u16 = 0xFF10;
/// Software: the independent watchdog restarted the hand (the control loop hung or the
/// firmware crashed). Reported at boot, cleared when the master starts the node.
pub const WATCHDOG_RESET: u16 = 0x6010;
