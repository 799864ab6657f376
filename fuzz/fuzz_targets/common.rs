//! What the gateway targets share: the running gateway core on a bus with nobody on it, on
//! tokio's paused clock.
//!
//! Not the hub: its wire runs on the wall clock, and on the paused clock the core's heartbeats
//! would come faster than a 1 Mbit/s wire drains them (the queue grew without bound).
use myohand_device::CanFrame;
use myohand_gateway::shell::{Gateway, Options};
use myohand_bus::canbus::{AsyncCanBus, BusError, Received};

/// A bus with no other node: every frame goes out and nothing ever comes back.
pub struct Empty(std::time::Instant);

impl AsyncCanBus for Empty {
    async fn send(&self, _frame: CanFrame) -> Result<(), BusError> {
        Ok(())
    }
    async fn recv(&self) -> Result<Received, BusError> {
        std::future::pending().await
    }
    fn try_send(&self, _frame: &CanFrame) -> Result<(), BusError> {
        Ok(())
    }
    fn now_us(&self) -> u64 {
        self.0.elapsed().as_micros() as u64
    }
}

/// The paused runtime and the gateway core on it (an SDO times out after 50 ms of it).
pub fn gateway() -> (tokio::runtime::Runtime, Gateway) {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().start_paused(true).build().unwrap();
    let gw = rt.block_on(async {
        Gateway::spawn_shared(Options { sdo_timeout_ms: 50, paused_clock: true, ..Options::default() }, || {
            Ok(Empty(std::time::Instant::now()))
        })
    });
    (rt, gw)
}

/// The invariant of every target that runs the core, after each input: the clients' frames
/// waiting for their share of the bus stay within the core's bound, whatever came in (a
/// request that timed out before it went out once stayed queued, and the queue grew).
pub fn assert_bounded(rt: &tokio::runtime::Runtime, gw: &Gateway) {
    let queued = rt.block_on(gw.stats()).expect("the core runs").core.queued;
    let max = myohand_master::master::Core::MAX_QUEUED;
    assert!(queued <= max, "{queued} client frames queued, past the bound of {max}");
}
