//! Values with units: `45N`, `4.5 N`, `300ms`, `0.3s`, `60%` to raw integers and back.
//!
//! A user always says which unit a value is in when the entry has one (a bare `45` for a force
//! is refused: 45 what?), and never gives a unit to a plain number. Conversion is exact or
//! refused: a value finer than the entry's resolution is an error, not silently rounded.

use crate::entry::{EntryRef, Sub};
use crate::types::{DataType, Quantity, Unit};

/// Why a value given by a user does not fit an entry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ValueError {
    /// Nothing was given.
    Empty,
    /// The number part does not parse.
    NotANumber,
    /// The entry has a unit and none was given.
    MissingUnit { expected: Unit },
    /// A unit was given that is not one of this entry's quantity.
    WrongUnit { expected: Unit },
    /// A unit was given to an entry that is a plain number.
    UnexpectedUnit,
    /// The value is finer than the entry's resolution (e.g. 4.55 N for a 0.1 N entry).
    TooFine { scale: f64, unit: Unit },
    /// The value is outside the entry's limits (given in the entry's unit).
    OutOfRange { min: f64, max: f64, unit: Unit },
    /// The entry is text, not a number.
    NotNumeric,
}

impl core::fmt::Display for ValueError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            ValueError::Empty => write!(f, "no value given"),
            ValueError::NotANumber => write!(f, "not a number"),
            ValueError::MissingUnit { expected } => {
                write!(f, "missing unit: write the value in {} (e.g. 10{})", expected.symbol(), expected.symbol())
            }
            ValueError::WrongUnit { expected } => {
                write!(f, "wrong unit: this entry is in {}", expected.symbol())?;
                let alts = accepted_symbols(expected.quantity());
                if !alts.is_empty() {
                    write!(f, " (accepted:")?;
                    for (s, _) in alts {
                        write!(f, " {s}")?;
                    }
                    write!(f, ")")?;
                }
                Ok(())
            }
            ValueError::UnexpectedUnit => write!(f, "this entry is a plain number: give it without a unit"),
            ValueError::TooFine { scale, unit } => {
                write!(f, "finer than the entry's resolution of {} {}", Fixed(scale, decimals_of(scale)), unit.symbol())
            }
            ValueError::OutOfRange { min, max, unit } => {
                let d = 3;
                write!(f, "out of range: allowed {} to {}", Trim(min, d), Trim(max, d))?;
                if !unit.symbol().is_empty() {
                    write!(f, " {}", unit.symbol())?;
                }
                Ok(())
            }
            ValueError::NotNumeric => write!(f, "this entry is text, not a number"),
        }
    }
}

/// Unit symbols a user may type for a quantity, with their factor to the quantity's base.
pub fn accepted_symbols(q: Quantity) -> &'static [(&'static str, f64)] {
    match q {
        Quantity::Dimensionless => &[],
        Quantity::Force => &[("N", 1.0), ("kN", 1000.0)],
        Quantity::Length => &[("mm", 1e-3), ("cm", 1e-2), ("m", 1.0)],
        Quantity::Angle => &[("deg", 1.0), ("°", 1.0), ("rad", 57.295_779_513_082_32)],
        Quantity::Time => &[("ms", 1e-3), ("s", 1.0), ("us", 1e-6), ("min", 60.0)],
        Quantity::Ratio => &[("permille", 1e-3), ("‰", 1e-3), ("%", 1e-2)],
        Quantity::Current => &[("mA", 1e-3), ("A", 1.0)],
        Quantity::Voltage => &[("mV", 1e-3), ("V", 1.0)],
        Quantity::Temperature => &[("degC", 1.0), ("°C", 1.0), ("C", 1.0)],
        Quantity::ThermalResistance => &[("degC/W", 1.0), ("K/W", 1.0)],
        Quantity::Resistance => &[("ohm", 1.0), ("Ω", 1.0), ("mohm", 1e-3)],
    }
}

/// Number of decimals needed to print one count of `scale` (0.1 -> 1, 0.01 -> 2).
pub fn decimals_of(scale: f64) -> usize {
    let mut d = 0;
    let mut s = scale;
    while d < 6 && (s - round_i64(s) as f64).abs() > 1e-9 {
        s *= 10.0;
        d += 1;
    }
    d
}

fn round_i64(x: f64) -> i64 {
    if x >= 0.0 {
        (x + 0.5) as i64
    } else {
        (x - 0.5) as i64
    }
}

/// Splits `"45.5 N"` into `("45.5", "N")`.
fn split_number(s: &str) -> (&str, &str) {
    let s = s.trim();
    let hex = s.starts_with("0x") || s.starts_with("0X");
    let end = s
        .char_indices()
        .find(|&(i, c)| {
            !(c.is_ascii_digit()
                || c == '.'
                || ((c == '-' || c == '+') && i == 0)
                || (hex && (i == 1 || c.is_ascii_hexdigit())))
        })
        .map(|(i, _)| i)
        .unwrap_or(s.len());
    (s[..end].trim(), s[end..].trim())
}

fn parse_number(s: &str) -> Result<f64, ValueError> {
    if let Some(h) = s.strip_prefix("0x").or_else(|| s.strip_prefix("0X")) {
        return u32::from_str_radix(h, 16).map(|v| v as f64).map_err(|_| ValueError::NotANumber);
    }
    if s.is_empty() || s == "-" || s == "+" || s == "." {
        return Err(ValueError::NotANumber);
    }
    s.parse::<f64>().map_err(|_| ValueError::NotANumber).and_then(|v| {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(ValueError::NotANumber)
        }
    })
}

impl Sub {
    /// Decimals to print one count of this entry.
    pub fn decimals(&self) -> usize {
        decimals_of(self.scale)
    }

    /// A raw value in the entry's display unit (450 -> 45.0 for a 0.1 N force).
    pub fn to_physical(&self, raw: i64) -> f64 {
        raw as f64 * self.scale
    }

    /// A value in the entry's display unit as the raw integer, rounded to the nearest count
    /// (45.04 -> 450 for a 0.1 N force); the inverse of [`Sub::to_physical`]. Not checked
    /// against the limits: [`Sub::check_raw`] does that.
    pub fn from_physical(&self, x: f64) -> i64 {
        let counts = x / self.scale;
        // Round half away from zero without libm (od is no_std and dependency-free).
        if counts >= 0.0 {
            (counts + 0.5) as i64
        } else {
            (counts - 0.5) as i64
        }
    }

    /// What one count is in the unit's SI base (a 1 mA count is 0.001 A, a 0.1 s count
    /// 0.1 s, a per mille 0.001): `scale` times the unit's factor to its base.
    pub const fn si_scale(&self) -> f64 {
        self.scale * self.unit.factor_to_base()
    }

    /// A raw value in the unit's SI base (1500 -> 1.5 for a current in mA).
    pub fn to_si(&self, raw: i64) -> f64 {
        raw as f64 * self.si_scale()
    }

    /// Parses a user's value with its unit into the raw integer, checked against the limits.
    pub fn parse_value(&self, text: &str, limits: (i64, i64)) -> Result<i64, ValueError> {
        if self.data_type == DataType::VisibleString {
            return Err(ValueError::NotNumeric);
        }
        let text = text.trim();
        if text.is_empty() {
            return Err(ValueError::Empty);
        }
        let (num, suffix) = split_number(text);
        let number = parse_number(num)?;
        let quantity = self.unit.quantity();
        let display = if quantity == Quantity::Dimensionless {
            let own = self.unit.symbol();
            if !suffix.is_empty() && suffix != own && !(self.unit == Unit::Count && suffix == "count") {
                return Err(ValueError::UnexpectedUnit);
            }
            number
        } else {
            if suffix.is_empty() {
                return Err(ValueError::MissingUnit { expected: self.unit });
            }
            let factor = accepted_symbols(quantity)
                .iter()
                .find(|(s, _)| *s == suffix)
                .map(|(_, f)| *f)
                .ok_or(ValueError::WrongUnit { expected: self.unit })?;
            number * factor / self.unit.factor_to_base()
        };
        let raw_f = display / self.scale;
        let (min, max) = limits;
        let out_of_range =
            ValueError::OutOfRange { min: self.to_physical(min), max: self.to_physical(max), unit: self.unit };
        if !raw_f.is_finite() || raw_f < min as f64 - 0.5 || raw_f > max as f64 + 0.5 {
            return Err(out_of_range);
        }
        let raw = round_i64(raw_f);
        if (raw_f - raw as f64).abs() > 1e-6 * (1.0 + raw_f.abs()) {
            return Err(ValueError::TooFine { scale: self.scale, unit: self.unit });
        }
        if raw < min || raw > max {
            return Err(out_of_range);
        }
        Ok(raw)
    }
}

impl EntryRef {
    /// Parses a user's value (`"45N"`) for this entry into its raw integer.
    pub fn parse_value(&self, text: &str) -> Result<i64, ValueError> {
        self.sub.parse_value(text, self.limits())
    }

    /// Checks a raw value against the entry's limits (what an SDO write must satisfy).
    pub fn check_raw(&self, raw: i64) -> Result<(), RangeError> {
        let (min, max) = self.limits();
        if raw > max {
            Err(RangeError::TooHigh)
        } else if raw < min {
            Err(RangeError::TooLow)
        } else {
            Ok(())
        }
    }

    /// Displays a raw value with its unit: `45.0 N`.
    pub fn display(&self, raw: i64) -> Display {
        Display { raw, scale: self.sub.scale, unit: self.sub.unit }
    }
}

/// A raw value outside the limits, split as CiA 301 does (0x06090031 / 0x06090032).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RangeError {
    TooHigh,
    TooLow,
}

impl RangeError {
    pub const fn abort_code(self) -> u32 {
        match self {
            RangeError::TooHigh => 0x0609_0031,
            RangeError::TooLow => 0x0609_0032,
        }
    }
}

/// A value formatted with its entry's resolution and unit.
#[derive(Clone, Copy, Debug)]
pub struct Display {
    raw: i64,
    scale: f64,
    unit: Unit,
}

impl core::fmt::Display for Display {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let d = decimals_of(self.scale);
        write!(f, "{}", Fixed(self.raw as f64 * self.scale, d))?;
        let s = self.unit.symbol();
        if !s.is_empty() {
            write!(f, " {s}")?;
        }
        Ok(())
    }
}

/// Fixed-point formatting of an f64 without std.
struct Fixed(f64, usize);
impl core::fmt::Display for Fixed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "{:.*}", self.1, self.0)
    }
}

/// Shortest of up to `d` decimals (trailing zeros dropped).
struct Trim(f64, usize);
impl core::fmt::Display for Trim {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let mut d = 0;
        while d < self.1 && (self.0 * 10f64.powi_ext(d as i32)).fract_ext().abs() > 1e-9 {
            d += 1;
        }
        write!(f, "{:.*}", d, self.0)
    }
}

trait FloatExt {
    fn powi_ext(self, n: i32) -> f64;
    fn fract_ext(self) -> f64;
}
impl FloatExt for f64 {
    fn powi_ext(self, n: i32) -> f64 {
        let mut r = 1.0;
        for _ in 0..n {
            r *= self;
        }
        r
    }
    fn fract_ext(self) -> f64 {
        self - round_i64(self) as f64
    }
}
