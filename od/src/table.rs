//! THE object dictionary of the myohand, declared once.
//!
//! Everything else derives from this table: the firmware's value store, the EDS
//! (`od/myohand.eds`), the reference `od/OBJECTS.md`, the CLI's names, units and limits.
//! Keep it sorted by index and sub-index (a test checks).
//!
//! Scales follow CANopen practice: integers in fixed units (0.1 N, 0.1 mm, 0.01 deg, ms,
//! per mille), converted by the descriptors to and from physical units.

use crate::entry::{calibration, comm, locked_all, tuning, Object, Sub};
use crate::types::{DataType::*, Storage, Unit, WriteHook};

/// Firmware version string reported in 0x100A.
pub const SOFTWARE_VERSION: &str = env!("CARGO_PKG_VERSION");
/// Hardware version reported in 0x1009: the ORTHOPUS myohand mechanics revision.
pub const HARDWARE_VERSION: &str = "myohand v1.2";
/// Vendor id in 0x1018:1. Not a CiA-registered id: integrators with a registered id replace it.
pub const VENDOR_ID: u32 = 0x4D59_4F00;
/// Product code in 0x1018:2.
pub const PRODUCT_CODE: u32 = 0x0000_0001;
/// Revision in 0x1018:3: major.minor of the dictionary interface in the high/low 16 bits.
pub const REVISION: u32 = 0x0001_0000;
/// The factory access key, "MYOH" in ASCII (0x2F00:1): the prosthetist's until the fitting
/// sets its own (0x2F00:3).
pub const FACTORY_KEY: u32 = 0x4D59_4F48;
/// The factory manufacturer key, "MYOM" in ASCII (0x2F00:1): opens the unit's calibration
/// until production sets the unit's own (0x2F00:7).
pub const MANUFACTURER_FACTORY_KEY: u32 = 0x4D59_4F4D;

/// The hardware's tolerance bands: the ranges of the unit's calibration (`(lowest,
/// highest)` in the entry's raw units), declared once for the dictionary and the firmware's
/// worst-case assumptions. A calibration may place a unit anywhere in its band, never outside
/// it (docs/safety.md, "Calibration").
pub mod band {
    /// 0x2800:1, motor torque constant (uN.m/A): 9,000 +-20 % (the winding's spread).
    pub const TORQUE_CONSTANT: (i64, i64) = (7_200, 10_800);
    /// 0x2800:2, no-load current (mA): 50 typical, up to twice it in a cold gearbox.
    pub const NO_LOAD_CURRENT: (i64, i64) = (0, 100);
    /// 0x2800:3, gear ratio (x100): 336 +-1 % (exact gears; the cable drum's radius).
    pub const GEAR_RATIO: (i64, i64) = (33_264, 33_936);
    /// 0x2800:4, gear efficiency (per mille): 345 +-15 % (the worm stage's friction).
    pub const GEAR_EFFICIENCY: (i64, i64) = (293, 397);
    /// 0x2800:5, transmission efficiency (per mille): 870 +-5 % (the cable path's friction).
    pub const TRANSMISSION_EFFICIENCY: (i64, i64) = (827, 914);
    /// 0x2800:6, efficiency tolerance (per mille): at least the hardware's 15 %.
    pub const EFFICIENCY_TOLERANCE: (i64, i64) = (150, 500);
    /// 0x2800:7, torque constant tolerance (per mille): at least the winding's 20 %.
    pub const TORQUE_CONSTANT_TOLERANCE: (i64, i64) = (200, 500);
    /// 0x2800:8, rotor inertia (g.mm2): 160 +-20 %.
    pub const ROTOR_INERTIA: (i64, i64) = (128, 192);
    /// 0x2800:9, transmission stiffness (0.1 N/mm): at least the 1 mm steel flexor's 18 N/mm
    /// (a stiffer one only slows the approach).
    pub const TRANSMISSION_STIFFNESS: (i64, i64) = (180, 360);
    /// 0x2300:8, motor resistance (mOhm): 650 +-20 %.
    pub const MOTOR_RESISTANCE: (i64, i64) = (520, 780);
    /// 0x2500:4, the pack's full-charge voltage (mV): 2S Li-ion, 4.10-4.30 V a cell.
    pub const FULL_VOLTAGE: (i64, i64) = (8_200, 8_600);
    /// 0x2500:5, the lowest plausible reading (mV): 2.0-3.0 V a cell.
    pub const PLAUSIBLE_MIN: (i64, i64) = (4_000, 6_000);
    /// 0x2600:1, current sense (uA a count): 34,912 +-5 % (the sense ratio after the unit's
    /// trim; a larger error is a sensor fault the motor's physics finds).
    pub const CURRENT_GAIN: (i64, i64) = (33_166, 36_658);
    /// 0x2600:2, current sense offset (counts): the ADC's and the sense's offset after the
    /// unit's trim (a free motor draws 1-6 counts: an offset error of one already reads it
    /// as nothing, which the sensor checks blame).
    pub const CURRENT_OFFSET: (i64, i64) = (-5, 5);
    /// 0x2600:3, battery sense (uV a count): 9,775 +-3 % (1 % divider, 2 % reference).
    pub const BATTERY_GAIN: (i64, i64) = (9_482, 10_068);
    /// 0x2600:4, temperature sense (m degC a count): 488 +-10 %.
    pub const TEMPERATURE_GAIN: (i64, i64) = (439, 537);
    /// 0x2600:5 and 7, angle sensor offsets (0.01 deg): +-0.5 deg, what a calibration against
    /// the mechanical stops leaves (the force estimate's window covers it: hand/mod.rs).
    pub const FINGER_OFFSET: (i64, i64) = (3_950, 4_050);
    pub const THUMB_OFFSET: (i64, i64) = (-550, -450);
    /// 0x2600:6 and 8, angle sensor gains (m deg a count): +-1 %, the resolution of the entry.
    pub const ANGLE_GAIN: (i64, i64) = (99, 101);
    /// 0x2600:9 and 10, the thumb's detent positions (0.01 deg): +-10 deg.
    pub const THUMB_OPPOSED_MAX: (i64, i64) = (500, 2_500);
    pub const THUMB_LATERAL_MIN: (i64, i64) = (6_500, 8_500);
}
/// Capacity of writable text entries (bytes), such as the hand label 0x2F01.
pub const TEXT_CAPACITY: usize = 32;
/// Default consumer heartbeat: the master (node 1) every 500 ms. Monitoring starts at the
/// master's first heartbeat, so a hand on a bus without a master is not in fault.
pub const DEFAULT_MASTER_HEARTBEAT: u32 = (1 << 16) | 500;
/// "save", the 0x1010 store signature.
pub const STORE_SIGNATURE: u32 = 0x6576_6173;
/// "load", the 0x1011 restore signature.
pub const RESTORE_SIGNATURE: u32 = 0x6461_6F6C;

/// Grip command codes (0x2000:1).
pub mod command {
    pub const STOP: u8 = 0;
    pub const OPEN: u8 = 1;
    pub const CLOSE: u8 = 2;
    pub const APERTURE: u8 = 3;
    pub const FORCE: u8 = 4;
    pub const RELEASE: u8 = 5;
}

/// Hand states (0x2001:1).
pub mod state {
    pub const HOLDING: u8 = 0;
    pub const OPENING: u8 = 1;
    pub const CLOSING: u8 = 2;
    pub const GRIPPING: u8 = 3;
    pub const STALLED: u8 = 4;
    pub const FAULT: u8 = 5;

    /// A state in words, for people.
    pub const fn name(s: u8) -> &'static str {
        match s {
            HOLDING => "idle / holding",
            OPENING => "opening",
            CLOSING => "closing",
            GRIPPING => "gripping at force",
            STALLED => "stalled",
            FAULT => "fault",
            _ => "?",
        }
    }
}

/// Grip modes (0x2001:2), from the passive thumb retropulsion sensor.
pub mod grip_mode {
    pub const UNKNOWN: u8 = 0;
    pub const OPPOSED: u8 = 1;
    pub const LATERAL: u8 = 2;

    /// A grip mode in words, for people.
    pub const fn name(m: u8) -> &'static str {
        match m {
            OPPOSED => "opposed (tripod)",
            LATERAL => "lateral (key)",
            _ => "thumb between positions",
        }
    }
}

/// Fault flags (0x2001:9), one bit per fault.
pub mod fault {
    pub const MASTER_LOST: u32 = 1 << 0;
    pub const COMMAND_TIMEOUT: u32 = 1 << 1;
    pub const STALL: u32 = 1 << 2;
    pub const ROTOR_HOT: u32 = 1 << 3;
    pub const STATOR_HOT: u32 = 1 << 4;
    pub const UNDERVOLTAGE: u32 = 1 << 5;
    pub const THUMB_INVALID: u32 = 1 << 6;
    pub const SENSOR: u32 = 1 << 7;
    pub const THUMB_SNAPPED: u32 = 1 << 8;
    pub const RPDO_TIMEOUT: u32 = 1 << 9;
    pub const THERMAL_GRADIENT: u32 = 1 << 10;
    pub const CURRENT_SENSOR: u32 = 1 << 11;
    pub const BATTERY_SENSOR: u32 = 1 << 12;
    pub const THUMB_SENSOR: u32 = 1 << 13;
    pub const TEMPERATURE_SENSOR: u32 = 1 << 14;
    pub const EMG_SENSOR: u32 = 1 << 15;
    /// The over-current trip did not fire on its test pulse (before a closing from rest).
    pub const TRIP_TEST: u32 = 1 << 16;
    /// Every sensor fault bit.
    pub const SENSOR_ANY: u32 =
        SENSOR | CURRENT_SENSOR | BATTERY_SENSOR | THUMB_SENSOR | TEMPERATURE_SENSOR | EMG_SENSOR;
    /// Names in bit order, for tools and docs.
    pub const NAMES: [&str; 17] = [
        "master lost",
        "command timeout",
        "stall",
        "rotor hot",
        "stator hot",
        "undervoltage",
        "thumb position invalid",
        "finger sensor fault",
        "thumb left lateral while gripping",
        "RPDO timeout",
        "rotor-stator difference",
        "current sensor fault",
        "battery sensor fault",
        "thumb sensor fault",
        "temperature sensor fault",
        "EMG electrode off",
        "over-current trip failed its test",
    ];
}

const MAP_NAMES: [&str; 8] = [
    "Mapped object 1",
    "Mapped object 2",
    "Mapped object 3",
    "Mapped object 4",
    "Mapped object 5",
    "Mapped object 6",
    "Mapped object 7",
    "Mapped object 8",
];
const ERR_NAMES: [&str; 8] = [
    "Standard error field 1",
    "Standard error field 2",
    "Standard error field 3",
    "Standard error field 4",
    "Standard error field 5",
    "Standard error field 6",
    "Standard error field 7",
    "Standard error field 8",
];
const HB_NAMES: [&str; 4] = [
    "Consumer heartbeat time 1",
    "Consumer heartbeat time 2",
    "Consumer heartbeat time 3",
    "Consumer heartbeat time 4",
];
const NUM: [&str; 8] = ["1", "2", "3", "4", "5", "6", "7", "8"];

/// A PDO mapping record: sub0 count (0..=8), subs 1..=8 mapping words `index<<16|sub<<8|bits`.
const fn mapping(count: u8, words: [u32; 8]) -> [Sub; 9] {
    let mut subs = [Sub::new(0, "Number of mapped objects", "count", Unsigned8)
        .range(0, 8)
        .default(count as i64)
        .store(Storage::Communication)
        .desc("Number of mapped objects; write 0 before changing the mapping, then the count."); 9];
    let mut i = 0;
    while i < 8 {
        subs[i + 1] = Sub::new(i as u8 + 1, MAP_NAMES[i], NUM[i], Unsigned32)
            .default(words[i] as i64)
            .store(Storage::Communication)
            .desc("Mapped object: index (bits 31-16), sub-index (15-8), length in bits (7-0).");
        i += 1;
    }
    subs
}

/// RPDO communication parameters: COB-ID, transmission type, event timer (reception timeout).
const fn rpdo_comm(cob: i64, enabled: bool) -> [Sub; 4] {
    let invalid = if enabled { 0 } else { 0x8000_0000 };
    locked_all(comm([
        Sub::highest(5),
        Sub::new(1, "COB-ID used by RPDO", "cob-id", Unsigned32)
            .default_node_id_plus(cob + invalid)
            .desc("COB-ID; bit 31 set = PDO disabled."),
        Sub::new(2, "Transmission type", "transmission", Unsigned8)
            .default(255)
            .desc("0-240 synchronous (on the next SYNC), 254/255 event-driven."),
        Sub::new(5, "Event timer", "timeout", Unsigned16)
            .unit(Unit::Millisecond, 1.0)
            .desc("Reception timeout; 0 = off. A missing RPDO raises an event."),
    ]))
}

/// TPDO communication parameters.
const fn tpdo_comm(cob: i64, enabled: bool, inhibit_100us: i64, event_ms: i64) -> [Sub; 5] {
    let invalid = if enabled { 0 } else { 0x8000_0000 };
    comm([
        Sub::highest(5),
        Sub::new(1, "COB-ID used by TPDO", "cob-id", Unsigned32)
            .default_node_id_plus(cob + invalid)
            .desc("COB-ID; bit 31 set = PDO disabled."),
        Sub::new(2, "Transmission type", "transmission", Unsigned8)
            .default(255)
            .desc("0 acyclic synchronous, 1-240 every n-th SYNC, 254/255 event-driven."),
        Sub::new(3, "Inhibit time", "inhibit", Unsigned16)
            .unit(Unit::Millisecond, 0.1)
            .default(inhibit_100us)
            .desc("Minimum time between two transmissions, in 100 us."),
        Sub::new(5, "Event timer", "event-timer", Unsigned16)
            .unit(Unit::Millisecond, 1.0)
            .default(event_ms)
            .desc("Periodic transmission of an event-driven TPDO; 0 = on change only."),
    ])
}

const fn errors() -> [Sub; 9] {
    let mut subs = [Sub::new(0, "Number of errors", "count", Unsigned8)
        .desc("Number of errors in the history; write 0 to clear it (any other value is refused).");
        9];
    let mut i = 0;
    while i < 8 {
        subs[i + 1] = Sub::new(i as u8 + 1, ERR_NAMES[i], NUM[i], Unsigned32)
            .ro()
            .desc("EMCY error code (bits 15-0) and manufacturer information; 1 is the newest.");
        i += 1;
    }
    subs
}

const fn heartbeat_consumers() -> [Sub; 5] {
    let mut subs = [Sub::highest(4); 5];
    let mut i = 0;
    while i < 4 {
        let default = if i == 0 { DEFAULT_MASTER_HEARTBEAT as i64 } else { 0 };
        subs[i + 1] = Sub::new(i as u8 + 1, HB_NAMES[i], NUM[i], Unsigned32)
            .default(default)
            .store(Storage::Communication)
            .locked()
            .desc("Node id (bits 23-16) and heartbeat time in ms (15-0) of a watched node; 0 = off. Sub 1 watches the master: turning it off (or to another node) is refused (0x08000022) while the master's heartbeat is watched.");
        i += 1;
    }
    subs
}

const fn signature_array(save: bool) -> [Sub; 4] {
    let (names, what) = if save {
        (
            ["Save all parameters", "Save communication parameters", "Save application parameters"],
            "Write \"save\" (0x65766173) to store (after the access key: the patient's settings are kept).",
        )
    } else {
        (
            [
                "Restore all default parameters",
                "Restore communication default parameters",
                "Restore application default parameters",
            ],
            "Write \"load\" (0x64616F6C) to restore the defaults at the next reset (after the access key).",
        )
    };
    let clis = ["all", "communication", "application"];
    let mut subs = [Sub::highest(3); 4];
    let mut i = 0;
    while i < 3 {
        subs[i + 1] = Sub::new(i as u8 + 1, names[i], clis[i], Unsigned32).default(1).locked().desc(what);
        i += 1;
    }
    subs
}

pub(crate) const RPDO1_MAP: [u32; 8] = [0x2000_0108, 0x2000_0210, 0x2000_0310, 0x2000_0410, 0, 0, 0, 0];
pub(crate) const TPDO1_MAP: [u32; 8] = [0x2001_0108, 0x2001_0208, 0x2001_0310, 0x2001_0410, 0x2001_0710, 0, 0, 0];
pub(crate) const TPDO2_MAP: [u32; 8] = [0x2001_0920, 0x2001_0810, 0x2001_0510, 0, 0, 0, 0, 0];
pub(crate) const TPDO3_MAP: [u32; 8] = [0x2001_0610, 0x2001_0A10, 0x2001_0B10, 0x1001_0008, 0, 0, 0, 0];
/// TPDO4 (off by default, switched on by the fitting tools): the EMG levels (0x2002).
pub(crate) const TPDO4_MAP: [u32; 8] = [0x2002_0110, 0x2002_0210, 0x2002_0310, 0x2002_0408, 0, 0, 0, 0];
const NONE_MAP: [u32; 8] = [0; 8];

/// The whole dictionary, sorted by index.
/// 0x1010: CiA 301's three groups, then the unit's calibration (manufacturer-specific sub 4;
/// 0x1011 has none: the defaults never replace a unit's calibration).
const STORE_SUBS: [Sub; 5] = {
    let s = signature_array(true);
    [
        Sub::highest(4),
        s[1],
        s[2],
        s[3],
        Sub::new(4, "Save calibration", "calibration", Unsigned32)
            .default(1)
            .manufacturer()
            .desc("Write \"save\" (0x65766173) to store the unit's calibration (after the manufacturer's key): sub 1 does not include it."),
    ]
};

pub const OBJECTS: &[Object] = &[
    // ---------------------------------------------------------------- communication (CiA 301)
    Object::var(0x1000, "Device type", "device-type", &[Sub::new(0, "Device type", "", Unsigned32)
        .constant()
        .desc("No CiA device profile exists for prostheses: 0 (manufacturer-specific).")]),
    Object::var(0x1001, "Error register", "error-register", &[Sub::new(0, "Error register", "", Unsigned8)
        .ro()
        .pdo()
        .desc("Bit 0 generic, 1 current, 2 voltage, 3 temperature, 4 communication, 7 manufacturer.")]),
    Object::array(0x1003, "Pre-defined error field", "error.history", &errors()).hook(WriteHook::ErrorHistory),
    Object::var(0x1005, "COB-ID SYNC", "comm.sync-cob-id", &[Sub::new(0, "COB-ID SYNC", "", Unsigned32)
        .default(0x80)
        .store(Storage::Communication)
        .desc("COB-ID of the SYNC object consumed.")]).hook(WriteHook::CobId),
    Object::var(0x1008, "Manufacturer device name", "device-name", &[Sub::new(0, "Manufacturer device name", "", VisibleString)
        .constant()
        .text("myohand")]),
    Object::var(0x1009, "Manufacturer hardware version", "hardware-version", &[Sub::new(0, "Manufacturer hardware version", "", VisibleString)
        .constant()
        .text(HARDWARE_VERSION)]),
    Object::var(0x100A, "Manufacturer software version", "software-version", &[Sub::new(0, "Manufacturer software version", "", VisibleString)
        .constant()
        .text(SOFTWARE_VERSION)]),
    Object::array(0x1010, "Store parameters", "store", &STORE_SUBS).hook(WriteHook::StoreParameters),
    Object::array(0x1011, "Restore default parameters", "restore", &signature_array(false)).hook(WriteHook::RestoreDefaults),
    Object::var(0x1014, "COB-ID EMCY", "comm.emcy-cob-id", &[Sub::new(0, "COB-ID EMCY", "", Unsigned32)
        .default_node_id_plus(0x80)
        .store(Storage::Communication)]).hook(WriteHook::CobId),
    Object::var(0x1015, "Inhibit time EMCY", "comm.emcy-inhibit", &[Sub::new(0, "Inhibit time EMCY", "", Unsigned16)
        .unit(Unit::Millisecond, 0.1)
        .default(100)
        .store(Storage::Communication)
        .desc("Minimum time between two EMCY messages, in 100 us.")]),
    Object::array(0x1016, "Consumer heartbeat time", "comm.heartbeat.consumer", &heartbeat_consumers()).hook(WriteHook::HeartbeatConsumer),
    Object::var(0x1017, "Producer heartbeat time", "comm.heartbeat.producer", &[Sub::new(0, "Producer heartbeat time", "", Unsigned16)
        .unit(Unit::Millisecond, 1.0)
        .default(1000)
        .store(Storage::Communication)
        .desc("Period of the hand's heartbeat; 0 = off.")]).hook(WriteHook::HeartbeatProducer),
    Object::record(0x1018, "Identity object", "identity", &[
        Sub::highest(4),
        Sub::new(1, "Vendor-ID", "vendor-id", Unsigned32).ro().default(VENDOR_ID as i64),
        Sub::new(2, "Product code", "product-code", Unsigned32).ro().default(PRODUCT_CODE as i64),
        Sub::new(3, "Revision number", "revision", Unsigned32).ro().default(REVISION as i64),
        Sub::new(4, "Serial number", "serial", Unsigned32).ro().desc("Set at production; identifies one hand."),
    ]),
    Object::array(0x1029, "Error behaviour", "comm.error-behaviour", &locked_all(comm([
        Sub::highest(2),
        Sub::new(1, "Communication error", "communication", Unsigned8)
            .range(0, 2)
            .desc("On heartbeat loss or bus-off: 0 pre-operational, 1 no change, 2 stopped. 1 (the hand stays operational without its master) is refused (0x08000022) while the master's heartbeat is watched."),
        Sub::new(2, "Internal device error", "internal", Unsigned8)
            .range(0, 2)
            .default(1)
            .desc("On a hand fault: 0 pre-operational, 1 no change, 2 stopped."),
    ]))).hook(WriteHook::ErrorBehaviour),
    Object::record(0x1200, "SDO server parameter", "comm.sdo", &[
        Sub::highest(2),
        Sub::new(1, "COB-ID client to server", "rx-cob-id", Unsigned32).ro().default_node_id_plus(0x600),
        Sub::new(2, "COB-ID server to client", "tx-cob-id", Unsigned32).ro().default_node_id_plus(0x580),
    ]),
    Object::record(0x1400, "RPDO1 communication parameter", "rpdo1", &rpdo_comm(0x200, true)).hook(WriteHook::PdoCommunication),
    Object::record(0x1401, "RPDO2 communication parameter", "rpdo2", &rpdo_comm(0x300, false)).hook(WriteHook::PdoCommunication),
    Object::record(0x1402, "RPDO3 communication parameter", "rpdo3", &rpdo_comm(0x400, false)).hook(WriteHook::PdoCommunication),
    Object::record(0x1403, "RPDO4 communication parameter", "rpdo4", &rpdo_comm(0x500, false)).hook(WriteHook::PdoCommunication),
    Object::record(0x1600, "RPDO1 mapping parameter", "rpdo1.map", &mapping(4, RPDO1_MAP)).hook(WriteHook::PdoMapping),
    Object::record(0x1601, "RPDO2 mapping parameter", "rpdo2.map", &mapping(0, NONE_MAP)).hook(WriteHook::PdoMapping),
    Object::record(0x1602, "RPDO3 mapping parameter", "rpdo3.map", &mapping(0, NONE_MAP)).hook(WriteHook::PdoMapping),
    Object::record(0x1603, "RPDO4 mapping parameter", "rpdo4.map", &mapping(0, NONE_MAP)).hook(WriteHook::PdoMapping),
    Object::record(0x1800, "TPDO1 communication parameter", "tpdo1", &tpdo_comm(0x180, true, 50, 20)).hook(WriteHook::PdoCommunication),
    Object::record(0x1801, "TPDO2 communication parameter", "tpdo2", &tpdo_comm(0x280, true, 100, 100)).hook(WriteHook::PdoCommunication),
    Object::record(0x1802, "TPDO3 communication parameter", "tpdo3", &tpdo_comm(0x380, false, 100, 500)).hook(WriteHook::PdoCommunication),
    Object::record(0x1803, "TPDO4 communication parameter", "tpdo4", &tpdo_comm(0x480, false, 100, 10)).hook(WriteHook::PdoCommunication),
    Object::record(0x1A00, "TPDO1 mapping parameter", "tpdo1.map", &mapping(5, TPDO1_MAP)).hook(WriteHook::PdoMapping),
    Object::record(0x1A01, "TPDO2 mapping parameter", "tpdo2.map", &mapping(3, TPDO2_MAP)).hook(WriteHook::PdoMapping),
    Object::record(0x1A02, "TPDO3 mapping parameter", "tpdo3.map", &mapping(4, TPDO3_MAP)).hook(WriteHook::PdoMapping),
    Object::record(0x1A03, "TPDO4 mapping parameter", "tpdo4.map", &mapping(4, TPDO4_MAP)).hook(WriteHook::PdoMapping),
    // ---------------------------------------------------------------- the hand profile
    Object::record(0x2000, "Grip command", "command", &[
        Sub::highest(4),
        Sub::new(1, "Command", "code", Unsigned8).range(0, 5).pdo()
            .desc("0 stop and hold, 1 open, 2 close, 3 go to aperture, 4 grip at target force, 5 release (open regardless of force)."),
        Sub::new(2, "Speed", "speed", Unsigned16).unit(Unit::PerMille, 1.0).range(0, 1000).default(1000).pdo()
            .desc("Speed, per mille of the tuned maximum for the direction."),
        Sub::new(3, "Target aperture", "aperture", Unsigned16).unit(Unit::Millimetre, 0.1).range(0, 1100).pdo()
            .desc("Target distance between finger and thumb contact points, for command 3."),
        Sub::new(4, "Target force", "force", Unsigned16).unit(Unit::Newton, 0.1).range(0, 1500).pdo()
            .desc("Target grip force for command 4; capped by the tuned maximum of the grip mode."),
    ]),
    Object::record(0x2001, "Hand status", "status", &[
        Sub::highest(12),
        Sub::new(1, "State", "state", Unsigned8).ro().pdo().range(0, 5)
            .desc("0 idle/holding, 1 opening, 2 closing, 3 gripping at force, 4 stalled, 5 fault."),
        Sub::new(2, "Grip mode", "grip-mode", Unsigned8).ro().pdo().range(0, 2)
            .desc("From the thumb sensor: 0 between positions, 1 opposed (tridigital), 2 lateral."),
        Sub::new(3, "Aperture", "aperture", Unsigned16).ro().pdo().unit(Unit::Millimetre, 0.1)
            .desc("Distance MT between the finger and thumb contact points."),
        Sub::new(4, "Grip force", "force", Unsigned16).ro().pdo().unit(Unit::Newton, 0.1)
            .desc("Estimated grip force (from motor current, or the force held)."),
        Sub::new(5, "Finger angle", "finger-angle", Integer16).ro().pdo().unit(Unit::Degree, 0.01),
        Sub::new(6, "Thumb retropulsion angle", "thumb-angle", Integer16).ro().pdo().unit(Unit::Degree, 0.01),
        Sub::new(7, "Motor current", "current", Integer16).ro().pdo().unit(Unit::MilliAmpere, 1.0),
        Sub::new(8, "Battery voltage", "battery", Unsigned16).ro().pdo().unit(Unit::MilliVolt, 1.0)
            .desc("Low-pass filtered battery voltage."),
        Sub::new(9, "Fault flags", "faults", Unsigned32).ro().pdo()
            .desc("Bit 0 master lost, 1 command timeout, 2 stall, 3 rotor hot, 4 stator hot, 5 undervoltage, 6 thumb position invalid, 7 finger sensor fault, 8 thumb left lateral while gripping, 9 RPDO timeout, 10 rotor-stator difference, 11 current sensor, 12 battery sensor, 13 thumb sensor, 14 temperature sensor fault, 15 an EMG electrode off, 16 the over-current trip failed its test (closing refused until a reset)."),
        Sub::new(10, "Rotor temperature", "rotor-temperature", Integer16).ro().pdo().unit(Unit::DegreeCelsius, 0.1)
            .desc("Estimated by the two-node thermal model."),
        Sub::new(11, "Stator temperature", "stator-temperature", Integer16).ro().pdo().unit(Unit::DegreeCelsius, 0.1),
        Sub::new(12, "Stall state", "stall", Unsigned8).ro().pdo().range(0, 2)
            .desc("0 none, 1 short stall (motor off), 2 long stall (restart on reversal or a stronger command)."),
    ]),
    Object::record(0x2002, "EMG levels", "emg-levels", &[
        Sub::highest(4),
        Sub::new(1, "Close channel level", "close", Unsigned16).ro().pdo().unit(Unit::Count, 1.0).range(0, 1023)
            .desc("The close channel's envelope (the front end's ADC counts, 0..1023), after the electrode swap (0x2200:7)."),
        Sub::new(2, "Open channel level", "open", Unsigned16).ro().pdo().unit(Unit::Count, 1.0).range(0, 1023)
            .desc("The open channel's envelope, after the electrode swap."),
        Sub::new(3, "EMG command", "command", Integer16).ro().pdo().unit(Unit::PerMille, 1.0).range(-1000, 1000)
            .desc("The command the two levels produce through the dead zones, full scales and response curve (0x2200); + closes. Shown whether or not the EMG drives the hand (0x2200:1)."),
        Sub::new(4, "EMG flags", "flags", Unsigned8).ro().pdo()
            .desc("Bit 0 the close level above its dead zone, bit 1 the open level above its dead zone, bit 2 both (co-contraction)."),
    ]),
    Object::record(0x2100, "Grip tuning", "grip", &tuning([
        Sub::highest(9),
        Sub::new(1, "Max grip force opposed", "max-force.opposed", Unsigned16).unit(Unit::Newton, 0.1).range(50, 1000).default(400)
            .desc("Never exceeded by more than 10 % in the opposed (tridigital) grip, whatever the object (docs/safety.md). At least 5 N: below it the glove's own resistance and the current sense's resolution are too large a part of it."),
        Sub::new(2, "Max grip force lateral", "max-force.lateral", Unsigned16).unit(Unit::Newton, 0.1).range(50, 1000).default(300)
            .desc("Never exceeded by more than 10 % in the lateral (key) grip."),
        Sub::new(3, "Max closing speed", "max-speed.close", Unsigned16).unit(Unit::PerMille, 1.0).range(1, 1000).default(1000)
            .desc("Per mille of the full motor command."),
        Sub::new(4, "Max opening speed", "max-speed.open", Unsigned16).unit(Unit::PerMille, 1.0).range(1, 1000).default(1000),
        Sub::new(5, "Command timeout", "timeout", Unsigned16).unit(Unit::Millisecond, 1.0).range(0, 10000).default(300).guard()
            .desc("Stop and hold when no command arrives for this long while moving; 0 = off, refused (0x08000022) while the master's heartbeat is watched."),
        Sub::new(6, "Acceleration limit", "accel", Unsigned16).unit(Unit::PerMillePer10Ms, 1.0).range(1, 1000).default(35)
            .desc("Slew limit when an EMG command's magnitude grows (it smooths the signal); a bus command reaches full speed within 100 ms."),
        Sub::new(7, "Deceleration limit", "decel", Unsigned16).unit(Unit::PerMillePer10Ms, 1.0).range(1, 1000).default(50)
            .desc("Slew limit when the command magnitude shrinks, also through zero on reversal."),
        Sub::new(8, "End-stop zone", "end-stop-zone", Unsigned16).unit(Unit::Degree, 0.01).range(0, 1000).default(300)
            .desc("Finger travel before each end stop over which the speed ramps down, to 15 % at the stop; it bounds the drive at once, not on the deceleration slew, whichever way the command points."),
        Sub::new(9, "Squeeze speed", "squeeze-speed", Unsigned16).unit(Unit::PerMille, 1.0).range(10, 1000).default(150)
            .desc("Speed once a contact force appears: the rotor's momentum must not squeeze past the force limit."),
    ])),
    Object::record(0x2200, "EMG input", "emg", &tuning([
        Sub::highest(8),
        Sub::new(1, "Input source", "source", Unsigned8).range(0, 1)
            .desc("0 CAN commands (0x2000), 1 local EMG (its controller format in sub 8)."),
        Sub::new(2, "Close dead zone", "dead-zone.close", Unsigned16).unit(Unit::Count, 1.0).range(0, 1023).default(80)
            .desc("Close-channel level below which the command is 0; must stay below the full scale."),
        Sub::new(3, "Open dead zone", "dead-zone.open", Unsigned16).unit(Unit::Count, 1.0).range(0, 1023).default(80),
        Sub::new(4, "Close full scale", "full-scale.close", Unsigned16).unit(Unit::Count, 1.0).range(1, 1023).default(600)
            .desc("Close-channel level giving the full command; in the one-site format, the level at and above which the hand closes (below it, above the dead zone, it opens)."),
        Sub::new(5, "Open full scale", "full-scale.open", Unsigned16).unit(Unit::Count, 1.0).range(1, 1023).default(500),
        Sub::new(6, "Response curve", "response", Unsigned8).range(0, 1).default(1)
            .desc("0 linear, 1 squared (finer control at low effort)."),
        Sub::new(7, "Swap electrodes", "swap", Unsigned8).range(0, 1)
            .desc("1 swaps the open and close channels."),
        Sub::new(8, "Controller format", "format", Unsigned8).range(0, 2)
            .desc("0 two-site proportional (the stronger site wins, a tie opens), 1 one-site three-state (the close input: rest holds, a moderate contraction opens, a strong one closes), 2 first-wins (two sites; the one that left its dead zone first keeps the command until it relaxes)."),
    ])),
    Object::record(0x2300, "Stall detection", "stall", &tuning([
        Sub::highest(8),
        Sub::new(1, "Stall ratio threshold", "ratio", Unsigned16).unit(Unit::PerMille, 1.0).range(100, 2000).default(750)
            .desc("Stall when 1000 R I / (cmd Vbat) exceeds this (1000 = a blocked motor)."),
        Sub::new(2, "Stall current threshold", "current", Unsigned16).unit(Unit::MilliAmpere, 1.0).range(100, 10000).default(1500),
        Sub::new(3, "Detection time", "detect-time", Unsigned16).unit(Unit::Millisecond, 1.0).range(1, 1000).default(50)
            .desc("How long both thresholds must be exceeded (the prototype's 5 cycles of 10 ms)."),
        Sub::new(4, "Short stall time", "short-time", Unsigned16).unit(Unit::Millisecond, 1.0).range(0, 10000).default(300)
            .desc("Motor forced off after a stall."),
        Sub::new(5, "Long stall time", "long-time", Unsigned16).unit(Unit::Millisecond, 1.0).range(0, 60000).default(1000)
            .desc("Until then, restart only on reversal or a stronger command."),
        Sub::new(6, "Restart factor", "restart-factor", Unsigned16).unit(Unit::PerMille, 1.0).range(1000, 3000).default(1100)
            .desc("A command this much stronger than at the stall restarts the motor."),
        Sub::new(7, "Minimum command", "min-command", Unsigned16).unit(Unit::PerMille, 1.0).range(0, 1000).default(125)
            .desc("The ratio is only evaluated above this command."),
        Sub::new(8, "Motor resistance", "motor-resistance", Unsigned16).unit(Unit::Ohm, 0.001).range(band::MOTOR_RESISTANCE.0, band::MOTOR_RESISTANCE.1).default(650)
            .store(Storage::Calibration).manufacturer()
            .desc("The winding's resistance at 20 degC: the unit's calibration (manufacturer's key)."),
    ])),
    Object::record(0x2400, "Thermal protection", "thermal", &tuning([
        Sub::highest(9),
        Sub::new(1, "Rotor thermal resistance", "rotor.resistance", Unsigned16).unit(Unit::DegreeCelsiusPerWatt, 0.01).range(10, 10000).default(600),
        Sub::new(2, "Rotor time constant", "rotor.time-constant", Unsigned16).unit(Unit::Second, 0.1).range(1, 10000).default(90),
        Sub::new(3, "Stator thermal resistance", "stator.resistance", Unsigned16).unit(Unit::DegreeCelsiusPerWatt, 0.01).range(10, 10000).default(700),
        Sub::new(4, "Stator time constant", "stator.time-constant", Unsigned16).unit(Unit::Second, 0.1).range(1, 60000).default(7500),
        Sub::new(5, "Ambient temperature", "ambient", Integer16).unit(Unit::DegreeCelsius, 0.1).range(-200, 500).default(210),
        Sub::new(6, "Stator limit", "stator.limit", Integer16).unit(Unit::DegreeCelsius, 0.1).range(200, 1200).default(700),
        Sub::new(7, "Rotor limit", "rotor.limit", Integer16).unit(Unit::DegreeCelsius, 0.1).range(200, 1500).default(900),
        Sub::new(8, "Rotor-stator difference limit", "difference-limit", Integer16).unit(Unit::DegreeCelsius, 0.1).range(50, 1000).default(400),
        Sub::new(9, "Hysteresis", "hysteresis", Integer16).unit(Unit::DegreeCelsius, 0.1).range(0, 200).default(50)
            .desc("A thermal stop clears this far below its limit."),
    ])),
    Object::record(0x2500, "Battery protection", "battery", &tuning([
        Sub::highest(5),
        Sub::new(1, "Undervoltage threshold", "undervoltage", Unsigned16).unit(Unit::MilliVolt, 1.0).range(5000, 12000).default(7000),
        Sub::new(2, "Filter time constant", "filter-time", Unsigned16).unit(Unit::Second, 0.1).range(1, 6000).default(300),
        Sub::new(3, "Hysteresis", "hysteresis", Unsigned16).unit(Unit::MilliVolt, 1.0).range(0, 2000).default(300),
        Sub::new(4, "Full-charge voltage", "full-voltage", Unsigned16).unit(Unit::MilliVolt, 1.0).range(band::FULL_VOLTAGE.0, band::FULL_VOLTAGE.1).default(8400)
            .store(Storage::Calibration).manufacturer()
            .desc("The unit's calibration (manufacturer's key). The pack's highest voltage (2S Li-ion: 8.4 V): the drive limits assume it, so a battery reading too low cannot raise the motor's voltage. A reading 10 % above it is a sensor fault."),
        Sub::new(5, "Lowest plausible reading", "plausible-min", Unsigned16).unit(Unit::MilliVolt, 1.0).range(band::PLAUSIBLE_MIN.0, band::PLAUSIBLE_MIN.1).default(5000)
            .store(Storage::Calibration).manufacturer()
            .desc("The unit's calibration (manufacturer's key). A battery reading below this is a sensor fault (2S Li-ion: 2.5 V a cell, where the pack's protection cuts it off)."),
    ])),
    Object::record(0x2600, "Calibration", "calibration", &calibration([
        Sub::highest(11),
        Sub::new(1, "Current sensor gain", "current-gain-ua-per-count", Unsigned32).range(band::CURRENT_GAIN.0, band::CURRENT_GAIN.1).default(34912)
            .desc("Micro-amperes per ADC count (VNH5019: 5 V / 1023 / 0.140 V/A)."),
        Sub::new(2, "Current sensor offset", "current-offset", Integer16).unit(Unit::Count, 1.0).range(band::CURRENT_OFFSET.0, band::CURRENT_OFFSET.1),
        Sub::new(3, "Battery sensor gain", "battery-gain-uv-per-count", Unsigned32).range(band::BATTERY_GAIN.0, band::BATTERY_GAIN.1).default(9775)
            .desc("Micro-volts per ADC count (5 V / 1023 through a 1:2 divider)."),
        Sub::new(4, "Temperature sensor gain", "temperature-gain-mdegc-per-count", Unsigned16).range(band::TEMPERATURE_GAIN.0, band::TEMPERATURE_GAIN.1).default(488)
            .desc("Milli-degrees Celsius per ADC count (10 mV/degC sensor)."),
        Sub::new(5, "Finger sensor offset", "finger-offset", Integer16).unit(Unit::Degree, 0.01).range(band::FINGER_OFFSET.0, band::FINGER_OFFSET.1).default(4000)
            .desc("Finger angle at ADC count 0."),
        Sub::new(6, "Finger sensor gain", "finger-gain-mdeg-per-count", Unsigned16).range(band::ANGLE_GAIN.0, band::ANGLE_GAIN.1).default(100),
        Sub::new(7, "Thumb sensor offset", "thumb-offset", Integer16).unit(Unit::Degree, 0.01).range(band::THUMB_OFFSET.0, band::THUMB_OFFSET.1).default(-500),
        Sub::new(8, "Thumb sensor gain", "thumb-gain-mdeg-per-count", Unsigned16).range(band::ANGLE_GAIN.0, band::ANGLE_GAIN.1).default(100),
        Sub::new(9, "Thumb opposed limit", "thumb.opposed-max", Integer16).unit(Unit::Degree, 0.01).range(band::THUMB_OPPOSED_MAX.0, band::THUMB_OPPOSED_MAX.1).default(1500)
            .desc("Below this retropulsion angle the thumb is opposed."),
        Sub::new(10, "Thumb lateral limit", "thumb.lateral-min", Integer16).unit(Unit::Degree, 0.01).range(band::THUMB_LATERAL_MIN.0, band::THUMB_LATERAL_MIN.1).default(7500)
            .desc("Above this retropulsion angle the thumb is lateral; must exceed the opposed limit."),
        Sub::new(11, "Mechanism", "mechanism", Unsigned8).range(0, 1).default(1)
            .desc("0 tridigital four-bar (reference), 1 cable hand with thumb retropulsion."),
    ])),
    Object::record(0x2700, "Usage statistics", "usage", &[
        Sub::highest(10),
        Sub::new(1, "Grip cycles", "grip-cycles", Unsigned32).ro().store(Storage::Persistent)
            .desc("A cycle is a close followed by an open."),
        Sub::new(2, "Direction changes", "direction-changes", Unsigned32).ro().store(Storage::Persistent),
        Sub::new(3, "Operating time", "operating-time", Unsigned32).ro().unit(Unit::Second, 1.0).store(Storage::Persistent),
        Sub::new(4, "Stalls", "stalls", Unsigned32).ro().store(Storage::Persistent),
        Sub::new(5, "Thermal alerts", "thermal-alerts", Unsigned32).ro().store(Storage::Persistent),
        Sub::new(6, "Undervoltage events", "undervoltage-events", Unsigned32).ro().store(Storage::Persistent),
        Sub::new(7, "Highest grip force", "highest-force", Unsigned16).ro().unit(Unit::Newton, 0.1).store(Storage::Persistent),
        Sub::new(8, "Reset statistics", "reset", Unsigned8).wo().locked().range(1, 1)
            .desc("Write 1 (after unlock) to reset the statistics."),
        Sub::new(9, "Store interval", "store-interval", Unsigned16).unit(Unit::Second, 1.0).range(300, 43200).default(900)
            .locked().store(Storage::Application)
            .desc("The statistics are written to memory at most this often (and on 0x1010 store): the flash wear budget, 10.8 years of round-the-clock use at 5 minutes (docs/safety.md)."),
        Sub::new(10, "Watchdog resets", "watchdog-resets", Unsigned32).ro().store(Storage::Persistent)
            .desc("Restarts by the independent watchdog: the control loop hung or the firmware crashed (each also an EMCY 0x6010 and a 0x1003 entry)."),
    ]).hook(WriteHook::UsageStatistics),
    Object::record(0x2800, "Drive train", "drive", &calibration([
        Sub::highest(9),
        Sub::new(1, "Motor torque constant", "torque-constant-unm-per-a", Unsigned32).range(band::TORQUE_CONSTANT.0, band::TORQUE_CONSTANT.1).default(9000)
            .desc("Micro-newton-metres per ampere (Portescap 22N78 class, 8 V winding)."),
        Sub::new(2, "Motor no-load current", "no-load-current", Unsigned16).unit(Unit::MilliAmpere, 1.0).range(band::NO_LOAD_CURRENT.0, band::NO_LOAD_CURRENT.1).default(50),
        Sub::new(3, "Gear ratio", "gear-ratio", Unsigned32).range(band::GEAR_RATIO.0, band::GEAR_RATIO.1).default(33600)
            .desc("Motor turns per finger turn, x100 (K24 4:1, worm 20:1, 1.8:1, 2.33:1 = 336)."),
        Sub::new(4, "Gear efficiency", "gear-efficiency", Unsigned16).unit(Unit::PerMille, 1.0).range(band::GEAR_EFFICIENCY.0, band::GEAR_EFFICIENCY.1).default(345)
            .desc("Motor to fingers (the irreversible worm stage dominates)."),
        Sub::new(5, "Transmission efficiency", "transmission-efficiency", Unsigned16).unit(Unit::PerMille, 1.0).range(band::TRANSMISSION_EFFICIENCY.0, band::TRANSMISSION_EFFICIENCY.1).default(870)
            .desc("Fingers to grip force (cable path or rod)."),
        Sub::new(6, "Efficiency tolerance", "efficiency-tolerance", Unsigned16).unit(Unit::PerMille, 1.0).range(band::EFFICIENCY_TOLERANCE.0, band::EFFICIENCY_TOLERANCE.1).default(150)
            .desc("How much more efficient than declared the drive train may be: the force estimate assumes the top of it. 150 for an uncalibrated hand; lower after a load-cell calibration."),
        Sub::new(7, "Torque constant tolerance", "torque-constant-tolerance", Unsigned16).unit(Unit::PerMille, 1.0).range(band::TORQUE_CONSTANT_TOLERANCE.0, band::TORQUE_CONSTANT_TOLERANCE.1).default(200)
            .desc("Spread of the motor's torque constant: assumed at its top until the hand measures its back-EMF while moving freely."),
        Sub::new(8, "Rotor inertia", "rotor-inertia-g-mm2", Unsigned16).range(band::ROTOR_INERTIA.0, band::ROTOR_INERTIA.1).default(160)
            .desc("Motor rotor inertia in g.mm2 (22N78: 1.6 g.cm2): sets the acceleration current and the braking time."),
        Sub::new(9, "Transmission stiffness", "transmission-stiffness-dn-per-mm", Unsigned16).range(band::TRANSMISSION_STIFFNESS.0, band::TRANSMISSION_STIFFNESS.1).default(180)
            .desc("Stiffness at the grip of the fingers, cable and thumb on a rigid object, in 0.1 N/mm (18 N/mm: 1 mm steel flexor, docs/safety.md): sets how fast the hand may meet an object for its force limit."),
    ])),
    Object::record(0x2900, "Storage", "storage", &[
        Sub::highest(4),
        Sub::new(1, "Pending", "pending", Unsigned8).ro().range(0, 15)
            .desc("Groups saved but not yet in memory (bit 0 communication, 1 application, 2 statistics and key, 3 LSS): the hand commits them while the motor is idle, each at most every 10 s and 100 times a day."),
        Sub::new(2, "Commits", "commits", Unsigned32).ro().desc("Records committed since start-up."),
        Sub::new(3, "Failed commits", "failed", Unsigned32).ro()
            .desc("Commits the memory refused since start-up (each an EMCY 0x5000; the record stays pending)."),
        Sub::new(4, "Page erases", "erases", Unsigned32).ro().desc("Flash pages erased since start-up: the wear."),
    ]),
    Object::record(0x2F00, "Access", "access", &[
        Sub::highest(7),
        Sub::new(1, "Unlock key", "key", Unsigned32).wo()
            .desc("The prosthetist's key unlocks the settings, the manufacturer's also the unit's calibration. The right key unlocks the protected entries until NMT reset or the timeout; a wrong key is refused (0x08000020) and counted. After 3 wrong keys in a row each try must wait longer (1 s, doubling up to 60 s, from the last wrong one or the boot): one sooner is refused (0x08000022) without being tried."),
        Sub::new(2, "Unlocked", "unlocked", Unsigned8).ro().range(0, 2)
            .desc("0 locked, 1 the prosthetist's settings, 2 the unit's calibration as well (the manufacturer's key)."),
        Sub::new(3, "New key", "new-key", Unsigned32).wo().locked().store(Storage::Persistent)
            .desc("Changes the access key (after unlock); kept across restore-defaults."),
        Sub::new(4, "Failed unlock attempts", "failed-attempts", Unsigned32).ro(),
        Sub::new(5, "Unlock timeout", "timeout", Unsigned16).unit(Unit::Second, 1.0).range(10, 3600).default(900)
            .locked().store(Storage::Application)
            .desc("The hand locks itself again after this long."),
        Sub::new(6, "Wrong keys in a row", "wrong-in-a-row", Unsigned32).ro().store(Storage::Persistent)
            .desc("Wrong keys since the last right one; kept across resets, so that a reset does not lift the wait."),
        Sub::new(7, "New manufacturer key", "new-manufacturer-key", Unsigned32).wo().manufacturer().store(Storage::Persistent)
            .desc("Changes the manufacturer's key (after unlocking with it): set per unit at production; kept across restore-defaults."),
    ]).hook(WriteHook::AccessKey),
    Object::var(0x2F01, "Hand label", "label", &[Sub::new(0, "Hand label", "", VisibleString)
        .text("")
        .locked()
        .store(Storage::Application)
        .desc("Free text, up to 32 bytes: the fitting's reference, set by the prosthetist.")]),
];
