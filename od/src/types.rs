//! The vocabulary of a dictionary entry: CANopen data types, access, storage, units.

/// CANopen basic data types used by the hand (CiA 301 table 44 codes).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DataType {
    Boolean,
    Integer8,
    Integer16,
    Integer32,
    Unsigned8,
    Unsigned16,
    Unsigned32,
    VisibleString,
}

impl DataType {
    /// The CiA 301 data type code, as written in EDS `DataType=`.
    pub const fn code(self) -> u16 {
        match self {
            DataType::Boolean => 0x0001,
            DataType::Integer8 => 0x0002,
            DataType::Integer16 => 0x0003,
            DataType::Integer32 => 0x0004,
            DataType::Unsigned8 => 0x0005,
            DataType::Unsigned16 => 0x0006,
            DataType::Unsigned32 => 0x0007,
            DataType::VisibleString => 0x0009,
        }
    }

    /// Size in bytes on the wire; `None` for strings (variable).
    pub const fn size_bytes(self) -> Option<usize> {
        match self {
            DataType::Boolean | DataType::Integer8 | DataType::Unsigned8 => Some(1),
            DataType::Integer16 | DataType::Unsigned16 => Some(2),
            DataType::Integer32 | DataType::Unsigned32 => Some(4),
            DataType::VisibleString => None,
        }
    }

    /// Size in bits, as used in PDO mapping entries (0 for strings).
    pub const fn size_bits(self) -> u8 {
        match self.size_bytes() {
            Some(n) => (n * 8) as u8,
            None => 0,
        }
    }

    pub const fn is_signed(self) -> bool {
        matches!(self, DataType::Integer8 | DataType::Integer16 | DataType::Integer32)
    }

    /// The range the type itself can hold.
    pub const fn type_bounds(self) -> (i64, i64) {
        match self {
            DataType::Boolean => (0, 1),
            DataType::Integer8 => (i8::MIN as i64, i8::MAX as i64),
            DataType::Integer16 => (i16::MIN as i64, i16::MAX as i64),
            DataType::Integer32 => (i32::MIN as i64, i32::MAX as i64),
            DataType::Unsigned8 => (0, u8::MAX as i64),
            DataType::Unsigned16 => (0, u16::MAX as i64),
            DataType::Unsigned32 => (0, u32::MAX as i64),
            DataType::VisibleString => (0, 0),
        }
    }

    /// Short name used by the CiA 309-3 ASCII protocol and the CLI (`u8`, `i16`, `vs`).
    pub const fn short_name(self) -> &'static str {
        match self {
            DataType::Boolean => "b",
            DataType::Integer8 => "i8",
            DataType::Integer16 => "i16",
            DataType::Integer32 => "i32",
            DataType::Unsigned8 => "u8",
            DataType::Unsigned16 => "u16",
            DataType::Unsigned32 => "u32",
            DataType::VisibleString => "vs",
        }
    }

    /// Every type of the dictionary.
    pub const ALL: [DataType; 8] = [
        DataType::Boolean,
        DataType::Integer8,
        DataType::Integer16,
        DataType::Integer32,
        DataType::Unsigned8,
        DataType::Unsigned16,
        DataType::Unsigned32,
        DataType::VisibleString,
    ];

    /// The type named by its short name (the CiA 309-3 spelling: `u16`, `i8`, `vs`, `b`).
    pub fn from_short_name(name: &str) -> Option<DataType> {
        DataType::ALL.into_iter().find(|t| t.short_name() == name)
    }

    /// The type with this CiA 301 code (EDS `DataType=`), if the dictionary has it.
    pub fn from_code(code: u16) -> Option<DataType> {
        DataType::ALL.into_iter().find(|t| t.code() == code)
    }

    /// Sign-extends or zero-extends the little-endian `raw` bits of this type.
    pub const fn from_raw_u32(self, raw: u32) -> i64 {
        match self {
            DataType::Integer8 => raw as u8 as i8 as i64,
            DataType::Integer16 => raw as u16 as i16 as i64,
            DataType::Integer32 => raw as i32 as i64,
            DataType::Boolean | DataType::Unsigned8 => (raw & 0xFF) as i64,
            DataType::Unsigned16 => (raw & 0xFFFF) as i64,
            DataType::Unsigned32 | DataType::VisibleString => raw as i64,
        }
    }
}

/// Access rights of an entry, as seen from the bus.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Access {
    /// Read-only and never changes (identity, sub0 of fixed records).
    Const,
    /// Read-only, changed by the device (status).
    ReadOnly,
    /// Write-only (keys, commands that have no meaningful read-back).
    WriteOnly,
    /// Read-write.
    ReadWrite,
}

impl Access {
    pub const fn readable(self) -> bool {
        !matches!(self, Access::WriteOnly)
    }
    pub const fn writable(self) -> bool {
        matches!(self, Access::WriteOnly | Access::ReadWrite)
    }
    /// EDS `AccessType=` spelling.
    pub const fn eds(self) -> &'static str {
        match self {
            Access::Const => "const",
            Access::ReadOnly => "ro",
            Access::WriteOnly => "wo",
            Access::ReadWrite => "rw",
        }
    }
}

/// Which store/restore group (0x1010/0x1011 sub 2 or 3) keeps an entry in non-volatile memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Storage {
    /// Volatile: lost at reset (commands, status).
    Volatile,
    /// Communication parameters, 0x1000-0x1FFF: 0x1010 sub 2.
    Communication,
    /// Application parameters, 0x2000-0x9FFF: 0x1010 sub 3.
    Application,
    /// Kept by the device itself (usage statistics), not by 0x1010 and not restored by 0x1011.
    Persistent,
    /// The unit's own calibration (sensor gains and offsets, the drive train, the motor's
    /// resistance, the mechanism): the manufacturer's, stored per unit by 0x1010 sub 4 under
    /// the manufacturer's key, never restored by 0x1011 and never part of a patient profile.
    Calibration,
}

/// Which key a write needs (0x2F00): none, the prosthetist's, or the manufacturer's (which
/// also opens the prosthetist's entries).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Lock {
    #[default]
    Open,
    /// The prosthetist's settings and the bus's guards.
    Prosthetist,
    /// The unit's calibration ([`Storage::Calibration`]).
    Manufacturer,
}

impl Lock {
    /// Who holds the key, in words (the CLI, the docs).
    pub const fn role(self) -> &'static str {
        match self {
            Lock::Open => "",
            Lock::Prosthetist => "prosthetist",
            Lock::Manufacturer => "manufacturer",
        }
    }
}

/// CANopen object type, as in EDS `ObjectType=`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ObjectKind {
    Var,
    Array,
    Record,
}

impl ObjectKind {
    pub const fn code(self) -> u8 {
        match self {
            ObjectKind::Var => 0x7,
            ObjectKind::Array => 0x8,
            ObjectKind::Record => 0x9,
        }
    }
}

/// A physical quantity an entry measures; units of the same quantity convert into each other.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Quantity {
    Dimensionless,
    Force,
    Length,
    Angle,
    Time,
    Ratio,
    Current,
    Voltage,
    Temperature,
    ThermalResistance,
    Resistance,
}

/// The unit an entry is displayed in. The entry's `scale` says how many of these one raw
/// count is (a force in 0.1 N has unit `Newton` and scale 0.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Unit {
    /// A plain number: codes, counts, flags, ADC counts.
    None,
    Newton,
    Millimetre,
    Degree,
    Millisecond,
    Second,
    PerMille,
    /// Per mille of the full command per 10 ms (the slew limits).
    PerMillePer10Ms,
    MilliAmpere,
    MilliVolt,
    DegreeCelsius,
    DegreeCelsiusPerWatt,
    Ohm,
    /// ADC counts.
    Count,
}

impl Unit {
    pub const fn quantity(self) -> Quantity {
        match self {
            Unit::None | Unit::Count | Unit::PerMillePer10Ms => Quantity::Dimensionless,
            Unit::Newton => Quantity::Force,
            Unit::Millimetre => Quantity::Length,
            Unit::Degree => Quantity::Angle,
            Unit::Millisecond | Unit::Second => Quantity::Time,
            Unit::PerMille => Quantity::Ratio,
            Unit::MilliAmpere => Quantity::Current,
            Unit::MilliVolt => Quantity::Voltage,
            Unit::DegreeCelsius => Quantity::Temperature,
            Unit::DegreeCelsiusPerWatt => Quantity::ThermalResistance,
            Unit::Ohm => Quantity::Resistance,
        }
    }

    /// The symbol printed after a value ("" for plain numbers).
    pub const fn symbol(self) -> &'static str {
        match self {
            Unit::None => "",
            Unit::Newton => "N",
            Unit::Millimetre => "mm",
            Unit::Degree => "deg",
            Unit::Millisecond => "ms",
            Unit::Second => "s",
            Unit::PerMille => "permille",
            Unit::PerMillePer10Ms => "permille/10ms",
            Unit::MilliAmpere => "mA",
            Unit::MilliVolt => "mV",
            Unit::DegreeCelsius => "degC",
            Unit::DegreeCelsiusPerWatt => "degC/W",
            Unit::Ohm => "ohm",
            Unit::Count => "counts",
        }
    }

    /// How many of the quantity's base unit one of this unit is.
    pub(crate) const fn factor_to_base(self) -> f64 {
        match self {
            Unit::Millimetre => 1e-3,
            Unit::Millisecond => 1e-3,
            Unit::PerMille => 1e-3,
            Unit::MilliAmpere => 1e-3,
            Unit::MilliVolt => 1e-3,
            _ => 1.0,
        }
    }
}

/// The device service that owns writes to an object: it checks a written value beyond its
/// range and lock, and carries out what the write means (CiA 301 gives most of these
/// objects semantics of their own). Declared per object in [`crate::table`], so that the
/// firmware's write pipeline dispatches on the declaration, not on index ranges.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WriteHook {
    /// Kept as written.
    None,
    /// 0x1003: only 0, which clears the history.
    ErrorHistory,
    /// 0x1010: the "save" signature stages the groups a sub names.
    StoreParameters,
    /// 0x1011: the "load" signature restores a group's defaults at the next reset.
    RestoreDefaults,
    /// 0x1005, 0x1014: an 11-bit identifier (the 29-bit flag is refused).
    CobId,
    /// 0x1016: one node watched by one entry at most; the consumer restarts.
    HeartbeatConsumer,
    /// 0x1017: the producer restarts with the new period.
    HeartbeatProducer,
    /// 0x1400-0x1403, 0x1800-0x1803: reserved identifiers and types refused, changed only
    /// while disabled; the PDO restarts.
    PdoCommunication,
    /// 0x1600-0x1603, 0x1A00-0x1A03: changed only while disabled and zeroed, checked as a
    /// whole; the PDO is resolved again.
    PdoMapping,
    /// 0x2F00: the key unlocks, a new key is stored.
    AccessKey,
    /// 0x2700: sub 8 resets the statistics.
    UsageStatistics,
    /// 0x1029: an error behaviour that keeps the hand operational without its master is
    /// refused while the master is watched.
    ErrorBehaviour,
}
