//! Descriptors of objects and sub-entries, built with `const fn`s so that the table in
//! [`crate::table`] reads like a datasheet.

use crate::types::{Access, DataType, Lock, ObjectKind, Storage, Unit, WriteHook};

/// A default value as declared: a number, a number relative to the node id (COB-IDs), or text.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DefaultValue {
    Int(i64),
    /// `$NODEID + offset` in EDS terms.
    NodeIdPlus(i64),
    Text(&'static str),
}

impl DefaultValue {
    /// The numeric default for a node id (0 for text).
    pub const fn resolve(self, node_id: u8) -> i64 {
        match self {
            DefaultValue::Int(v) => v,
            DefaultValue::NodeIdPlus(v) => v + node_id as i64,
            DefaultValue::Text(_) => 0,
        }
    }
}

/// Names and CLI names are for the tools (`std`): the firmware image carries none of them
/// (measured: the dictionary's texts are a fifth of its flash).
const fn text_for_tools(t: &'static str) -> &'static str {
    if cfg!(feature = "std") {
        t
    } else {
        ""
    }
}

/// One sub-entry of an object (for a VAR, its only entry, sub 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sub {
    pub sub: u8,
    /// EDS `ParameterName`.
    pub name: &'static str,
    /// The part of the CLI name after the object's (empty for a VAR).
    pub cli: &'static str,
    pub data_type: DataType,
    pub access: Access,
    pub unit: Unit,
    /// Units per raw count: a force in 0.1 N has `unit: Newton, scale: 0.1`.
    pub scale: f64,
    pub min: Option<i64>,
    pub max: Option<i64>,
    pub default: DefaultValue,
    pub pdo_mappable: bool,
    pub storage: Storage,
    /// The key writes need first (0x2F00).
    pub lock: Lock,
    /// 0 turns a safety guard off (the command watchdog): refused while the master's
    /// heartbeat is watched (docs/safety.md, "Guards stay on").
    pub guard: bool,
    pub description: &'static str,
}

impl Sub {
    /// A read-write, volatile, unlimited entry with default 0; refine with the builders.
    pub const fn new(sub: u8, name: &'static str, cli: &'static str, data_type: DataType) -> Sub {
        Sub {
            sub,
            name: text_for_tools(name),
            cli: text_for_tools(cli),
            data_type,
            access: Access::ReadWrite,
            unit: Unit::None,
            scale: 1.0,
            min: None,
            max: None,
            default: DefaultValue::Int(0),
            pdo_mappable: false,
            storage: Storage::Volatile,
            lock: Lock::Open,
            guard: false,
            description: "",
        }
    }
    /// Sub 0 of a record or array: the highest sub-index supported, constant.
    pub const fn highest(n: u8) -> Sub {
        Sub::new(0, "Highest sub-index supported", "count", DataType::Unsigned8)
            .access(Access::Const)
            .default(n as i64)
            .desc("Highest sub-index supported by this object.")
    }
    pub const fn access(mut self, a: Access) -> Sub {
        self.access = a;
        self
    }
    pub const fn ro(self) -> Sub {
        self.access(Access::ReadOnly)
    }
    pub const fn wo(self) -> Sub {
        self.access(Access::WriteOnly)
    }
    pub const fn constant(self) -> Sub {
        self.access(Access::Const)
    }
    pub const fn unit(mut self, unit: Unit, scale: f64) -> Sub {
        self.unit = unit;
        self.scale = scale;
        self
    }
    pub const fn range(mut self, min: i64, max: i64) -> Sub {
        self.min = Some(min);
        self.max = Some(max);
        self
    }
    pub const fn default(mut self, v: i64) -> Sub {
        self.default = DefaultValue::Int(v);
        self
    }
    pub const fn default_node_id_plus(mut self, v: i64) -> Sub {
        self.default = DefaultValue::NodeIdPlus(v);
        self
    }
    pub const fn text(mut self, s: &'static str) -> Sub {
        self.default = DefaultValue::Text(s);
        self
    }
    pub const fn pdo(mut self) -> Sub {
        self.pdo_mappable = true;
        self
    }
    pub const fn store(mut self, s: Storage) -> Sub {
        self.storage = s;
        self
    }
    /// Writes need the prosthetist's key.
    pub const fn locked(mut self) -> Sub {
        self.lock = Lock::Prosthetist;
        self
    }
    /// Writes need the manufacturer's key.
    pub const fn manufacturer(mut self) -> Sub {
        self.lock = Lock::Manufacturer;
        self
    }
    /// Whether writes need a key at all.
    pub const fn needs_unlock(&self) -> bool {
        !matches!(self.lock, Lock::Open)
    }
    /// 0 turns a guard off: refused while the master is watched ([`Sub::guard`]).
    pub const fn guard(mut self) -> Sub {
        self.guard = true;
        self
    }
    /// The description (kept where `std` is on: tools, EDS, docs; the firmware needs none).
    pub const fn desc(mut self, d: &'static str) -> Sub {
        if cfg!(feature = "std") {
            self.description = d;
        }
        self
    }
}

/// An object of the dictionary: an index with its sub-entries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Object {
    pub index: u16,
    pub name: &'static str,
    /// CLI group name (`grip`, `rpdo1`, `comm.heartbeat`); a VAR's full CLI name.
    pub cli: &'static str,
    pub kind: ObjectKind,
    /// Sorted by sub-index; records and arrays start with sub 0.
    pub subs: &'static [Sub],
    /// The device service that checks a write to this object and carries out its effect
    /// (none: the value is kept as written, once its range and lock allow it).
    pub hook: WriteHook,
}

impl Object {
    pub const fn var(index: u16, name: &'static str, cli: &'static str, sub: &'static [Sub]) -> Object {
        Object {
            index,
            name: text_for_tools(name),
            cli: text_for_tools(cli),
            kind: ObjectKind::Var,
            subs: sub,
            hook: WriteHook::None,
        }
    }
    pub const fn record(index: u16, name: &'static str, cli: &'static str, subs: &'static [Sub]) -> Object {
        Object {
            index,
            name: text_for_tools(name),
            cli: text_for_tools(cli),
            kind: ObjectKind::Record,
            subs,
            hook: WriteHook::None,
        }
    }
    pub const fn array(index: u16, name: &'static str, cli: &'static str, subs: &'static [Sub]) -> Object {
        Object {
            index,
            name: text_for_tools(name),
            cli: text_for_tools(cli),
            kind: ObjectKind::Array,
            subs,
            hook: WriteHook::None,
        }
    }

    /// Declares the service that owns writes to this object.
    pub const fn hook(mut self, hook: WriteHook) -> Object {
        self.hook = hook;
        self
    }

    /// The sub-entry with this sub-index.
    pub fn sub(&self, sub: u8) -> Option<&'static Sub> {
        let subs: &'static [Sub] = self.subs;
        subs.binary_search_by_key(&sub, |s| s.sub).ok().map(|i| &subs[i])
    }
}

/// Marks every writable sub of a tuning record as stored with the application parameters and
/// protected by the access key: the prosthetist's settings (a sub already declared the unit's
/// calibration stays it).
pub const fn tuning<const N: usize>(mut subs: [Sub; N]) -> [Sub; N] {
    let mut i = 0;
    while i < N {
        if subs[i].access.writable() && !matches!(subs[i].storage, Storage::Calibration) {
            subs[i].storage = Storage::Application;
            subs[i].lock = Lock::Prosthetist;
        }
        i += 1;
    }
    subs
}

/// Marks every writable sub of a calibration record as the unit's calibration: stored per
/// unit ([`Storage::Calibration`]) and written only under the manufacturer's key. Its ranges
/// are the hardware's tolerance bands ([`crate::table::band`]).
pub const fn calibration<const N: usize>(mut subs: [Sub; N]) -> [Sub; N] {
    let mut i = 0;
    while i < N {
        if subs[i].access.writable() {
            subs[i].storage = Storage::Calibration;
            subs[i].lock = Lock::Manufacturer;
        }
        i += 1;
    }
    subs
}

/// Marks every writable sub as needing the access key (the guards of the bus: the master's
/// watch, the error behaviour, the command stream's timeout).
pub const fn locked_all<const N: usize>(mut subs: [Sub; N]) -> [Sub; N] {
    let mut i = 0;
    while i < N {
        if subs[i].access.writable() {
            subs[i].lock = Lock::Prosthetist;
        }
        i += 1;
    }
    subs
}

/// Marks every writable sub as a stored communication parameter.
pub const fn comm<const N: usize>(mut subs: [Sub; N]) -> [Sub; N] {
    let mut i = 0;
    while i < N {
        if subs[i].access.writable() {
            subs[i].storage = Storage::Communication;
        }
        i += 1;
    }
    subs
}

/// Reference to one sub-entry together with its object: what lookups return.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EntryRef {
    pub object: &'static Object,
    pub sub: &'static Sub,
    /// Position of this entry in [`crate::entries`] order: the firmware's value-table slot.
    pub ordinal: usize,
}

impl EntryRef {
    pub fn index(&self) -> u16 {
        self.object.index
    }
    pub fn subindex(&self) -> u8 {
        self.sub.sub
    }
    /// The limits that apply to writes: declared ones, else the data type's.
    pub fn limits(&self) -> (i64, i64) {
        let (tmin, tmax) = self.sub.data_type.type_bounds();
        (self.sub.min.unwrap_or(tmin), self.sub.max.unwrap_or(tmax))
    }
    /// Writes `object.sub` CLI name into `out`; returns the used prefix of it.
    pub fn cli_name<'b>(&self, out: &'b mut [u8; 64]) -> &'b str {
        let o = self.object.cli.as_bytes();
        let s = self.sub.cli.as_bytes();
        let mut n = 0;
        for &b in o {
            out[n] = b;
            n += 1;
        }
        if !s.is_empty() {
            out[n] = b'.';
            n += 1;
            for &b in s {
                out[n] = b;
                n += 1;
            }
        }
        core::str::from_utf8(&out[..n]).unwrap_or("")
    }
    /// Does `name` equal this entry's CLI name? (no allocation)
    pub fn cli_matches(&self, name: &str) -> bool {
        let o = self.object.cli;
        let s = self.sub.cli;
        if s.is_empty() {
            return name == o;
        }
        name.len() == o.len() + 1 + s.len()
            && name.starts_with(o)
            && name.as_bytes()[o.len()] == b'.'
            && name.ends_with(s)
    }
}
