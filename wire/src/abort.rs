//! SDO abort codes (CiA 301 table 22), the ones this node answers with.

/// An SDO abort code.
#[derive(Clone, Copy, PartialEq, Eq, Debug, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TOGGLE_BIT: AbortCode = AbortCode(0x0503_0000);
    pub const TIMEOUT: AbortCode = AbortCode(0x0504_0000);
    pub const BAD_COMMAND: AbortCode = AbortCode(0x0504_0001);
    pub const BAD_BLOCK_SIZE: AbortCode = AbortCode(0x0504_0002);
    pub const BAD_SEQUENCE: AbortCode = AbortCode(0x0504_0003);
    pub const CRC_ERROR: AbortCode = AbortCode(0x0504_0004);
    pub const UNSUPPORTED_ACCESS: AbortCode = AbortCode(0x0601_0000);
    pub const WRITE_ONLY: AbortCode = AbortCode(0x0601_0001);
    pub const READ_ONLY: AbortCode = AbortCode(0x0601_0002);
    pub const NO_OBJECT: AbortCode = AbortCode(0x0602_0000);
    /// Access failed due to a hardware error (the memory refused a record).
    pub const HARDWARE: AbortCode = AbortCode(0x0606_0000);
    pub const NOT_MAPPABLE: AbortCode = AbortCode(0x0604_0041);
    pub const PDO_TOO_LONG: AbortCode = AbortCode(0x0604_0042);
    pub const PARAMETER_INCOMPATIBLE: AbortCode = AbortCode(0x0604_0043);
    pub const LENGTH_MISMATCH: AbortCode = AbortCode(0x0607_0010);
    pub const TOO_LONG: AbortCode = AbortCode(0x0607_0012);
    pub const TOO_SHORT: AbortCode = AbortCode(0x0607_0013);
    pub const NO_SUB: AbortCode = AbortCode(0x0609_0011);
    pub const INVALID_VALUE: AbortCode = AbortCode(0x0609_0030);
    pub const VALUE_TOO_HIGH: AbortCode = AbortCode(0x0609_0031);
    pub const VALUE_TOO_LOW: AbortCode = AbortCode(0x0609_0032);
    pub const GENERAL: AbortCode = AbortCode(0x0800_0000);
    pub const CANNOT_STORE: AbortCode = AbortCode(0x0800_0020);
    pub const LOCAL_CONTROL: AbortCode = AbortCode(0x0800_0021);
    pub const DEVICE_STATE: AbortCode = AbortCode(0x0800_0022);

    /// What the code means, in words (for tools and logs).
    pub const fn meaning(self) -> &'static str {
        match self.0 {
            0x0503_0000 => "toggle bit not alternated",
            0x0504_0000 => "SDO protocol timed out",
            0x0504_0001 => "command specifier not valid or unknown",
            0x0504_0002 => "invalid block size",
            0x0504_0003 => "invalid sequence number",
            0x0504_0004 => "CRC error",
            0x0504_0005 => "out of memory",
            0x0601_0000 => "unsupported access to an object",
            0x0601_0001 => "attempt to read a write-only object",
            0x0601_0002 => "attempt to write a read-only object",
            0x0602_0000 => "object does not exist in the object dictionary",
            0x0604_0041 => "object cannot be mapped to the PDO",
            0x0604_0042 => "the number and length of the mapped objects exceed the PDO length",
            0x0604_0043 => "general parameter incompatibility",
            0x0604_0047 => "general internal incompatibility in the device",
            0x0606_0000 => "access failed due to a hardware error",
            0x0607_0010 => "data type does not match, length of service parameter does not match",
            0x0607_0012 => "data type does not match, length of service parameter too high",
            0x0607_0013 => "data type does not match, length of service parameter too low",
            0x0609_0011 => "sub-index does not exist",
            0x0609_0030 => "invalid value for parameter",
            0x0609_0031 => "value of parameter written too high",
            0x0609_0032 => "value of parameter written too low",
            0x0609_0036 => "maximum value is less than minimum value",
            0x0800_0000 => "general error",
            0x0800_0020 => "data cannot be transferred or stored to the application (locked, or a wrong signature)",
            0x0800_0021 => "data cannot be transferred or stored because of local control",
            0x0800_0022 => "data cannot be transferred or stored because of the present device state",
            _ => "unknown abort code",
        }
    }
}

impl core::fmt::Display for AbortCode {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "0x{:08X} ({})", self.0, self.meaning())
    }
}

impl core::error::Error for AbortCode {}
