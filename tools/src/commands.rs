//! The commands that talk to a hand.

use std::path::Path;

use anyhow::{anyhow, bail, Context};
use myohand_od::pdo::{rpdo1_cob_id, GripCommand};
use myohand_od::table::{command, fault, grip_mode, state};
use myohand_od::{by_name, suggest, EntryRef};
use myohand_wire::CanFrame;

use crate::client::{cli, Client, Sdo, Value};
use crate::dictionary;
use crate::report::{Identity, Info, ScanRow, Status, Usage};
use myohand_master::cia309_client::AsciiClient;
use myohand_master::sdo_client::SdoError;

/// Looks up a CLI name, with the nearest name as a hint when it does not exist.
pub fn entry(name: &str) -> anyhow::Result<EntryRef> {
    by_name(name).ok_or_else(|| {
        let hint = suggest(name).map(|e| format!(" (did you mean `{}`?)", cli(&e))).unwrap_or_default();
        anyhow!("no entry named `{name}`{hint}; `myohand dictionary` lists them all")
    })
}

/// Where the access key comes from: `--key-file`, `MYOHAND_KEY`, or a prompt on a terminal.
pub fn access_key(key_file: Option<&Path>) -> anyhow::Result<u32> {
    key_for(myohand_od::Lock::Prosthetist, key_file)
}

/// The key for a lock, from the same places; off a terminal with none given, the error names
/// whose key it is and the simulated hand's factory one.
fn key_for(lock: myohand_od::Lock, key_file: Option<&Path>) -> anyhow::Result<u32> {
    use myohand_od::table::{FACTORY_KEY, MANUFACTURER_FACTORY_KEY};
    if let Some(k) = myohand_master::od_client::given_key(key_file)? {
        return Ok(k);
    }
    let (what, prompt, factory) = match lock {
        myohand_od::Lock::Manufacturer => (
            "this is the unit's calibration: it needs the manufacturer's key",
            "manufacturer key: ",
            MANUFACTURER_FACTORY_KEY,
        ),
        _ => ("this needs the hand's access key", "access key: ", FACTORY_KEY),
    };
    if !std::io::IsTerminal::is_terminal(&std::io::stdin()) {
        bail!(
            "{what}: give it with --key-file FILE or MYOHAND_KEY (the built-in simulated hand has the factory one, 0x{factory:08X})"
        );
    }
    Ok(myohand_master::od_client::parse_key(&rpassword::prompt_password(prompt).context("reading the key")?)?)
}

/// Asks `question` on a terminal and goes on only on a yes; `--yes` skips it. Off a
/// terminal, or on any other answer, nothing is done and the error says so (`what` names
/// what was not done: "nothing was changed").
pub fn confirm(yes: bool, question: &str, what: &str) -> anyhow::Result<()> {
    if yes {
        return Ok(());
    }
    if !std::io::IsTerminal::is_terminal(&std::io::stdin()) {
        bail!("not a terminal: confirm with --yes; {what}");
    }
    let answer = dialoguer::Confirm::new().with_prompt(question).default(false).interact().context("asking")?;
    if !answer {
        bail!("cancelled; {what}");
    }
    Ok(())
}

/// `params [GROUP]` and `get NAME`: rows with the hand's values.
pub fn rows(c: &mut Client, entries: &[EntryRef]) -> anyhow::Result<Vec<dictionary::Row>> {
    entries
        .iter()
        .map(|e| {
            let raw = if e.sub.access.readable() { c.read(e)?.json() } else { serde_json::Value::Null };
            Ok(dictionary::row(e, raw, c.node))
        })
        .collect()
}

/// `set NAME VALUE`: checked here (name, unit, range, writability) before anything is sent.
pub fn set(c: &mut Client, name: &str, value: &str, key_file: Option<&Path>) -> anyhow::Result<dictionary::Row> {
    let e = entry(name)?;
    if !e.sub.access.writable() {
        bail!("{name} is read-only");
    }
    let text_entry = e.sub.data_type == myohand_od::DataType::VisibleString;
    let raw =
        if text_entry { None } else { Some(e.parse_value(value).map_err(|err| anyhow!("{name} = {value}: {err}"))?) };
    if e.sub.lock == myohand_od::Lock::Manufacturer {
        let key = key_for(myohand_od::Lock::Manufacturer, key_file)?;
        let calibration =
            || format!("{name} is the unit's calibration: the manufacturer's key opens it, not the prosthetist's");
        c.unlock(key).map_err(|err| anyhow!("{}: {err}", calibration()))?;
        if status_of(c, 0x2F00, 2)? != myohand_od::Lock::Manufacturer as i64 {
            bail!("{}; this key opened the prosthetist's settings only, nothing was written", calibration());
        }
    } else if e.sub.needs_unlock() {
        let key = access_key(key_file)?;
        c.unlock(key)?;
    }
    match raw {
        Some(r) => c.write(&e, r)?,
        None => c.write_text(&e, value)?,
    }
    let back = if e.sub.access.readable() { c.read(&e)?.json() } else { serde_json::Value::Null };
    Ok(dictionary::row(&e, back, c.node))
}

fn status_of(c: &mut Client, index: u16, sub: u8) -> anyhow::Result<i64> {
    match c.read(&myohand_od::entry(index, sub).expect("a declared entry"))? {
        Value::Int(v) => Ok(v),
        Value::Text(_) => Ok(0),
    }
}

fn status_u(c: &mut Client, sub: u8) -> anyhow::Result<i64> {
    status_of(c, 0x2001, sub)
}

pub fn state_name(s: i64) -> &'static str {
    state::name(s as u8)
}

pub fn mode_name(m: i64) -> &'static str {
    grip_mode::name(m as u8)
}

pub fn fault_names(bits: i64) -> Vec<&'static str> {
    fault::NAMES.iter().enumerate().filter(|(i, _)| bits & (1 << i) != 0).map(|(_, n)| *n).collect()
}

/// The value of a status entry (0x2001) in its declared unit.
fn status_physical(c: &mut Client, sub: u8) -> anyhow::Result<f64> {
    Ok(myohand_od::declared(0x2001, sub).to_physical(status_u(c, sub)?))
}

/// The hand's status (0x2001).
pub fn status(c: &mut Client) -> anyhow::Result<Status> {
    Ok(Status {
        state: state_name(status_u(c, 1)?),
        grip_mode: mode_name(status_u(c, 2)?),
        aperture_mm: status_physical(c, 3)?,
        force_n: status_physical(c, 4)?,
        finger_deg: status_physical(c, 5)?,
        thumb_deg: status_physical(c, 6)?,
        current_ma: status_u(c, 7)?,
        battery_v: myohand_od::declared(0x2001, 8).to_si(status_u(c, 8)?),
        faults: fault_names(status_u(c, 9)?),
        rotor_c: status_physical(c, 10)?,
        stator_c: status_physical(c, 11)?,
    })
}

/// `info`: identity, firmware, status, usage statistics.
pub fn info(c: &mut Client) -> anyhow::Result<Info> {
    let mut text = |n: &str| -> anyhow::Result<String> {
        Ok(match c.read(&entry(n)?)? {
            Value::Text(t) => t,
            Value::Int(v) => v.to_string(),
        })
    };
    let identity = Identity {
        device: text("device-name")?,
        hardware: text("hardware-version")?,
        firmware: text("software-version")?,
        label: text("label")?,
        vendor_id: int(c, "identity.vendor-id")?,
        product_code: int(c, "identity.product-code")?,
        revision: int(c, "identity.revision")?,
        serial: int(c, "identity.serial")?,
    };
    let highest = entry("usage.highest-force")?;
    let usage = Usage {
        grip_cycles: int(c, "usage.grip-cycles")?,
        direction_changes: int(c, "usage.direction-changes")?,
        operating_time_s: int(c, "usage.operating-time")?,
        stalls: int(c, "usage.stalls")?,
        thermal_alerts: int(c, "usage.thermal-alerts")?,
        undervoltage_events: int(c, "usage.undervoltage-events")?,
        highest_force_n: highest.sub.to_physical(int(c, "usage.highest-force")?),
    };
    Ok(Info { node: c.node, identity, status: status(c)?, usage })
}

/// A number entry by its CLI name.
fn int(c: &mut Client, name: &str) -> anyhow::Result<i64> {
    match c.read(&entry(name)?)? {
        Value::Int(v) => Ok(v),
        Value::Text(_) => bail!("`{name}` is text, not a number"),
    }
}

/// The grip command codes by name.
pub fn grip_code(action: &str) -> anyhow::Result<u8> {
    Ok(match action {
        "stop" => command::STOP,
        "open" => command::OPEN,
        "close" => command::CLOSE,
        "aperture" => command::APERTURE,
        "force" => command::FORCE,
        "release" => command::RELEASE,
        other => bail!("unknown grip action `{other}`: use open, close, stop, release, aperture VALUE or force VALUE"),
    })
}

/// Starts the node and streams a grip command by RPDO1 for `ms` (a master's 100 ms rhythm).
pub fn grip(
    c: &mut Client,
    code: u8,
    speed_permille: u16,
    aperture_dmm: u16,
    force_dn: u16,
    ms: u64,
) -> anyhow::Result<()> {
    c.start_node()?;
    c.wait(5);
    if c.via_gateway() {
        // Through the gateway: the command object by SDO, refreshed every 100 ms (the hand's
        // command timeout watches writes of it, by RPDO or SDO alike).
        let w = |c: &mut Client, sub: u8, v: u16| -> anyhow::Result<()> {
            let e = myohand_od::entry(0x2000, sub).map_err(|e| anyhow::anyhow!("{e:?}"))?;
            Ok(c.write(&e, v as i64)?)
        };
        w(c, 2, speed_permille)?;
        w(c, 3, aperture_dmm)?;
        w(c, 4, force_dn)?;
        let mut left = ms;
        while left > 0 {
            w(c, 1, code as u16)?;
            let step = left.min(100);
            c.wait(step);
            left -= step;
        }
        return Ok(());
    }
    let cmd = GripCommand { code, speed_permille, aperture_dmm, force_dn };
    let frame = CanFrame::new(rpdo1_cob_id(c.node), &cmd.encode()).expect("RPDO1");
    let mut left = ms;
    while left > 0 {
        c.link()?.send(frame);
        let step = left.min(100);
        c.wait(step);
        left -= step;
    }
    Ok(())
}

/// What a node says of itself: device type (0x1000) and identity (0x1018:1-4).
struct NodeIdentity {
    device_type: u32,
    ids: [Option<u32>; 4],
}

/// Reads a node's identity by SDO; `None` when it does not answer 0x1000 (no such node).
fn identity(upload: &mut dyn FnMut(u16, u8) -> Result<Vec<u8>, SdoError>) -> Option<NodeIdentity> {
    use myohand_master::od_client::le_u32;
    let device_type = le_u32(&upload(0x1000, 0).ok()?);
    let mut ids = [None; 4];
    for (sub, v) in (1u8..).zip(ids.iter_mut()) {
        *v = upload(0x1018, sub).ok().map(|b| le_u32(&b));
    }
    Some(NodeIdentity { device_type, ids })
}

fn scan_row(node: u8, state: &str, i: &NodeIdentity) -> ScanRow {
    let [vendor_id, product_code, revision, serial] = i.ids;
    let myohand =
        vendor_id == Some(myohand_od::table::VENDOR_ID) && product_code == Some(myohand_od::table::PRODUCT_CODE);
    ScanRow {
        node,
        state: state.to_string(),
        device_type: i.device_type,
        vendor_id,
        product_code,
        revision,
        serial,
        myohand,
    }
}

/// SDO timeout of a scan's probes: a node on the bus answers within a few milliseconds.
const PROBE_TIMEOUT_MS: u64 = 30;

/// `scan`: asks every node id for its device type and identity (short SDO timeouts).
pub fn scan(c: &mut Client, up_to: u8) -> anyhow::Result<Vec<ScanRow>> {
    if let Some(ascii) = c.gateway_session() {
        return scan_via_gateway(ascii, up_to);
    }
    // Heartbeats tell the states: a little over one default period (1 s) collects them.
    use myohand_master::nmt_master::State;
    let mut states = std::collections::BTreeMap::new();
    for (_, f) in c.wait(1100) {
        if let Some(h) = myohand_wire::nmt::Heartbeat::decode(&f) {
            states.insert(h.node, State::from_byte(h.state));
        }
    }
    let mut found = Vec::new();
    let (node, timeout) = (c.node, c.timeout_ms());
    c.set_timeout_ms(PROBE_TIMEOUT_MS);
    for id in 2..=up_to {
        // (1 is this tool.)
        c.retarget(id);
        let Some(ident) = identity(&mut |i, sub| c.upload(i, sub)) else { continue };
        let state = states.get(&id).copied().flatten().map_or("unknown", State::name);
        found.push(scan_row(id, state, &ident));
    }
    c.retarget(node);
    c.set_timeout_ms(timeout);
    Ok(found)
}

/// One scanning session's ids: the nodes that answer. A broken session (the gateway's
/// connection failed) is an error, not silence.
fn probe(mut s: AsciiClient, ids: &[u8]) -> anyhow::Result<Vec<(u8, NodeIdentity)>> {
    let mut found = Vec::new();
    for &id in ids {
        s.node = id;
        let mut broken = None;
        let ident = identity(&mut |i, sub| {
            s.upload(i, sub).inspect_err(|e| {
                if matches!(e, SdoError::Protocol(_)) {
                    broken = Some(e.to_string());
                }
            })
        });
        if let Some(why) = broken {
            anyhow::bail!("scanning node {id} through the gateway: {why}");
        }
        found.extend(ident.map(|i| (id, i)));
    }
    Ok(found)
}

/// Through the gateway: the states are the gateway's (`_nodes`), and the ids are probed in
/// parallel over several sessions (the gateway runs transfers to different nodes at once).
fn scan_via_gateway(a: &mut AsciiClient, up_to: u8) -> anyhow::Result<Vec<ScanRow>> {
    const SESSIONS: usize = 8;
    // Another 309-3 gateway (CANopenLinux's canopend) does not know `_nodes`: states unknown.
    let states: std::collections::BTreeMap<u8, String> = match a.nodes() {
        Ok(v) => v.into_iter().collect(),
        Err(myohand_master::cia309_client::AsciiError::Refused(_)) => Default::default(),
        Err(e) => return Err(e.into()),
    };
    let mut sessions = Vec::new();
    for _ in 0..SESSIONS {
        let mut s = a.fork()?;
        s.set_sdo_timeout(PROBE_TIMEOUT_MS)?;
        sessions.push(s);
    }
    let ids: Vec<u8> = (2..=up_to).collect();
    let mut found: Vec<(u8, NodeIdentity)> = std::thread::scope(|scope| {
        let workers: Vec<_> = sessions
            .into_iter()
            .enumerate()
            .map(|(k, s)| {
                let mine: Vec<u8> = ids.iter().copied().skip(k).step_by(SESSIONS).collect();
                scope.spawn(move || probe(s, &mine))
            })
            .collect();
        let mut all = Vec::new();
        for w in workers {
            all.extend(w.join().unwrap_or_else(|_| Err(anyhow::anyhow!("a scanning session failed")))?);
        }
        anyhow::Ok(all)
    })?;
    found.sort_by_key(|(id, _)| *id);
    let rows = found.iter().map(|(id, i)| scan_row(*id, states.get(id).map_or("unknown", String::as_str), i));
    Ok(rows.collect())
}
