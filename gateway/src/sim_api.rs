//! The sim-only HTTP endpoint (`myohand-gateway --sim --http ...`): the simulated patient on
//! the simulated hand's EMG inputs, driven from a browser or a test so that a whole fitting
//! can be done without a patient. It is routed only with `--sim`, behind the same token and
//! throttle as the rest of the API.
//!
//! - `GET  /api/sim/patient`: what the patient does (`close`, `open`: activations as
//!   fractions of a maximal contraction; `close_lifted_off`, `open_lifted_off`);
//! - `POST /api/sim/patient/effort` with `{"close": 0.6, "open": 0, "ramp_ms": 200}`;
//! - `POST /api/sim/patient/lift-off` with `{"close": false, "open": true}`;
//! - `POST /api/sim/object` with `{"size_mm": 40, "stiffness_n_per_mm": 10}` (a force gauge
//!   between the fingers), or `{}` to take it away.
//!
//! A value out of range is refused (400, in words) and changes nothing.

use axum::body::Bytes;
use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::{get, post};
use axum::{Json, Router};
use myohand_sim::patient::{Effort, Remote};
use serde_json::{json, Value};

type Answer = Result<Json<Value>, (StatusCode, Json<Value>)>;

fn refused(why: impl std::fmt::Display) -> (StatusCode, Json<Value>) {
    (StatusCode::BAD_REQUEST, Json(json!({ "error": why.to_string() })))
}

fn observed(r: &Remote) -> Json<Value> {
    Json(json!(r.observed()))
}

async fn patient(State(r): State<Remote>) -> Json<Value> {
    observed(&r)
}

async fn effort(State(r): State<Remote>, body: Bytes) -> Answer {
    let e: Effort = serde_json::from_slice(&body)
        .map_err(|e| refused(format!("an effort is {{\"close\": 0.6, \"open\": 0, \"ramp_ms\": 200}}: {e}")))?;
    r.contract(e).map_err(refused)?;
    Ok(Json(json!({ "ok": true })))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct LiftOff {
    close: bool,
    open: bool,
}

async fn lift_off(State(r): State<Remote>, body: Bytes) -> Answer {
    let l: LiftOff = serde_json::from_slice(&body)
        .map_err(|e| refused(format!("a lift-off is {{\"close\": false, \"open\": true}}: {e}")))?;
    r.lift_off(l.close, l.open);
    Ok(Json(json!({ "ok": true })))
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Gauge {
    size_mm: f64,
    stiffness_n_per_mm: f64,
}

async fn object(State(r): State<Remote>, body: Bytes) -> Answer {
    let text = std::str::from_utf8(&body).map_err(|_| refused("the body is not UTF-8"))?.trim();
    if text.is_empty() || text == "{}" {
        r.hold_object(None);
        return Ok(Json(json!({ "ok": true, "object": null })));
    }
    let g: Gauge = serde_json::from_str(text)
        .map_err(|e| refused(format!("an object is {{\"size_mm\": 40, \"stiffness_n_per_mm\": 10}} (or {{}}): {e}")))?;
    if !(5.0..=110.0).contains(&g.size_mm) || !(0.1..=1000.0).contains(&g.stiffness_n_per_mm) {
        return Err(refused("an object is 5 to 110 mm across, 0.1 to 1000 N/mm stiff"));
    }
    r.hold_object(Some((g.size_mm, g.stiffness_n_per_mm)));
    Ok(Json(json!({ "ok": true })))
}

/// The routes, to merge into [`crate::http::router_with`].
pub fn routes(remote: Remote) -> Router {
    Router::new()
        .route("/api/sim/patient", get(patient))
        .route("/api/sim/patient/effort", post(effort))
        .route("/api/sim/patient/lift-off", post(lift_off))
        .route("/api/sim/object", post(object))
        .with_state(remote)
}
