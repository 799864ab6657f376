//! What the commands return: typed results, each `Serialize` (the `--json` output) and
//! `Display` (what a prosthetist reads). The commands build them; `main` only chooses which
//! of the two to print.

use std::fmt;

use serde::Serialize;

/// The hand's status (0x2001), in its units.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Status {
    pub state: &'static str,
    pub grip_mode: &'static str,
    pub aperture_mm: f64,
    pub force_n: f64,
    pub finger_deg: f64,
    pub thumb_deg: f64,
    pub current_ma: i64,
    pub battery_v: f64,
    pub faults: Vec<&'static str>,
    pub rotor_c: f64,
    pub stator_c: f64,
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let faults = if self.faults.is_empty() { "none".to_string() } else { self.faults.join(", ") };
        writeln!(f, "  {:<18} {}", "state", self.state)?;
        writeln!(f, "  {:<18} {}", "grip mode", self.grip_mode)?;
        writeln!(f, "  {:<18} {:.1} mm", "aperture", self.aperture_mm)?;
        writeln!(f, "  {:<18} {:.1} N", "force", self.force_n)?;
        writeln!(
            f,
            "  {:<18} {} mA, battery {:.2} V, motor {:.1}/{:.1} degC",
            "current", self.current_ma, self.battery_v, self.rotor_c, self.stator_c
        )?;
        writeln!(f, "  {:<18} {}", "faults", faults)
    }
}

/// A node's identity: CiA 301's 0x1008-0x100A and 0x1018, and the hand's label.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Identity {
    pub device: String,
    pub hardware: String,
    pub firmware: String,
    pub vendor_id: i64,
    pub product_code: i64,
    pub revision: i64,
    pub serial: i64,
    pub label: String,
}

/// The usage statistics (0x2700).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Usage {
    pub grip_cycles: i64,
    pub direction_changes: i64,
    pub operating_time_s: i64,
    pub stalls: i64,
    pub thermal_alerts: i64,
    pub undervoltage_events: i64,
    pub highest_force_n: f64,
}

/// `info`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Info {
    pub node: u8,
    pub identity: Identity,
    pub status: Status,
    pub usage: Usage,
}

impl fmt::Display for Info {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (id, u) = (&self.identity, &self.usage);
        writeln!(f, "myohand node {}", self.node)?;
        writeln!(
            f,
            "  {} ({}), firmware {}, serial {}, label {:?}",
            id.device, id.hardware, id.firmware, id.serial, id.label
        )?;
        write!(f, "{}", self.status)?;
        writeln!(
            f,
            "  usage: {} grip cycles, {} direction changes, {} s, {} stalls, {} thermal alerts, highest force {:.1} N",
            u.grip_cycles, u.direction_changes, u.operating_time_s, u.stalls, u.thermal_alerts, u.highest_force_n
        )
    }
}

/// One node a scan found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScanRow {
    pub node: u8,
    pub state: String,
    pub device_type: u32,
    pub vendor_id: Option<u32>,
    pub product_code: Option<u32>,
    pub revision: Option<u32>,
    pub serial: Option<u32>,
    /// Its identity is myohand's: od/myohand.eds describes it.
    pub myohand: bool,
}

impl fmt::Display for ScanRow {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let hex = |v: Option<u32>| v.map_or("-".to_string(), |v| format!("0x{v:08X}"));
        write!(
            f,
            "node {:>3}  {:<15} vendor {} product {} rev {} serial {}{}",
            self.node,
            self.state,
            hex(self.vendor_id),
            hex(self.product_code),
            hex(self.revision),
            self.serial.map_or("-".to_string(), |s| s.to_string()),
            if self.myohand { "  myohand (od/myohand.eds)" } else { "" }
        )
    }
}

/// `test closing-time` and `test grip-force`: the master library's results (the gateway's
/// fitting page shows the same).
pub use myohand_master::bench::{ClosingTime, GripForce};

#[cfg(test)]
mod tests {
    use super::*;

    fn status() -> Status {
        Status {
            state: "gripping at force",
            grip_mode: "opposed (tripod)",
            aperture_mm: 41.25,
            force_n: 24.96,
            finger_deg: 12.0,
            thumb_deg: 5.0,
            current_ma: 812,
            battery_v: 8.123,
            faults: vec!["stall", "undervoltage"],
            rotor_c: 33.33,
            stator_c: 30.0,
        }
    }

    #[test]
    fn the_status_reads_in_units_with_its_faults_in_words() {
        let text = status().to_string();
        assert!(text.contains("aperture           41.2 mm"), "{text}");
        assert!(text.contains("812 mA, battery 8.12 V, motor 33.3/30.0 degC"), "{text}");
        assert!(text.contains("faults             stall, undervoltage"), "{text}");
        let none = Status { faults: vec![], ..status() }.to_string();
        assert!(none.contains("faults             none"), "{none}");
    }

    #[test]
    fn the_json_keeps_the_field_names_scripts_read() {
        let v = serde_json::to_value(status()).unwrap();
        assert_eq!(v["force_n"], 24.96);
        assert_eq!(v["faults"], serde_json::json!(["stall", "undervoltage"]));
    }

    #[test]
    fn a_scan_row_without_an_identity_shows_dashes() {
        let row = ScanRow {
            node: 5,
            state: "unknown".into(),
            device_type: 0x191,
            vendor_id: None,
            product_code: Some(1),
            revision: None,
            serial: None,
            myohand: false,
        };
        assert_eq!(row.to_string(), "node   5  unknown         vendor - product 0x00000001 rev - serial -");
    }
}
