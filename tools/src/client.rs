//! The hand as the CLI talks to it: dictionary entries read and written by SDO, with every
//! failure in words; on a bus (frames through a [`Link`]) or through the gateway's CiA 309-3
//! interface (`--gateway HOST:PORT`: SDO and NMT only, the gateway owns the bus).

use anyhow::anyhow;
use myohand_master::cia309_client::AsciiClient;
use myohand_master::sdo_client::{SdoClient, SdoError, Step};
use myohand_wire::CanFrame;

use crate::link::Link;

pub use myohand_master::od_client::{cli, Sdo, Value};

enum Transport {
    Bus { link: Box<dyn Link>, sdo: SdoClient },
    Gateway { ascii: AsciiClient, start: std::time::Instant },
}

pub struct Client {
    transport: Transport,
    pub node: u8,
}

impl Client {
    pub fn new(link: Box<dyn Link>, node: u8) -> Client {
        Client { transport: Transport::Bus { link, sdo: SdoClient::new(node) }, node }
    }

    /// Through the gateway.
    pub fn gateway(ascii: AsciiClient) -> Client {
        let node = ascii.node;
        Client { transport: Transport::Gateway { ascii, start: std::time::Instant::now() }, node }
    }

    /// The 309-3 session, when the client goes through the gateway.
    pub fn gateway_session(&mut self) -> Option<&mut AsciiClient> {
        match &mut self.transport {
            Transport::Gateway { ascii, .. } => Some(ascii),
            Transport::Bus { .. } => None,
        }
    }

    pub fn via_gateway(&self) -> bool {
        matches!(self.transport, Transport::Gateway { .. })
    }

    /// The bus, for commands that need frames (PDO streams, monitoring, recording).
    pub fn link(&mut self) -> anyhow::Result<&mut dyn Link> {
        match &mut self.transport {
            Transport::Bus { link, .. } => Ok(link.as_mut()),
            Transport::Gateway { .. } => Err(anyhow!(
                "this command needs the bus itself (frames), which the gateway keeps: use --bus IFACE or --sim \
                 (through the gateway: info, params, get, set, unlock, store, profile, scan, grip, status)"
            )),
        }
    }

    /// Takes the link back (to wrap it, as the log recorder does).
    pub fn into_link(self) -> anyhow::Result<Box<dyn Link>> {
        match self.transport {
            Transport::Bus { link, .. } => Ok(link),
            Transport::Gateway { .. } => Err(anyhow!("recording and replaying needs the bus itself (frames), which the gateway keeps: use --bus IFACE or --sim")),
        }
    }

    /// Starts the node (NMT start).
    pub fn start_node(&mut self) -> anyhow::Result<()> {
        let node = self.node;
        match &mut self.transport {
            Transport::Bus { link, .. } => {
                link.send(
                    myohand_wire::nmt::NmtFrame::new(myohand_wire::nmt::NmtCommand::StartRemoteNode, node).to_frame(),
                );
                Ok(())
            }
            Transport::Gateway { ascii, .. } => Ok(ascii.nmt(node, "start")?),
        }
    }

    /// Points the client at another node of the same bus (its SDO channel and id).
    pub fn retarget(&mut self, node: u8) {
        self.node = node;
        match &mut self.transport {
            Transport::Bus { sdo, .. } => {
                let timeout = sdo.timeout_ms;
                *sdo = SdoClient::new(node);
                sdo.timeout_ms = timeout;
            }
            Transport::Gateway { ascii, .. } => ascii.node = node,
        }
    }

    pub fn timeout_ms(&self) -> u64 {
        match &self.transport {
            Transport::Bus { sdo, .. } => sdo.timeout_ms,
            Transport::Gateway { ascii, .. } => ascii.timeout_ms(),
        }
    }

    pub fn set_timeout_ms(&mut self, ms: u64) {
        match &mut self.transport {
            Transport::Bus { sdo, .. } => sdo.timeout_ms = ms,
            // The gateway refuses only out-of-range values, which callers do not give.
            Transport::Gateway { ascii, .. } => {
                let _ = ascii.set_sdo_timeout(ms);
            }
        }
    }

    pub fn now_us(&self) -> u64 {
        match &self.transport {
            Transport::Bus { link, .. } => link.now_us(),
            Transport::Gateway { start, .. } => start.elapsed().as_micros() as u64,
        }
    }

    fn run(link: &mut dyn Link, sdo: &mut SdoClient, first: [u8; 8]) -> Result<Vec<u8>, SdoError> {
        link.send(CanFrame::full(sdo.request_id(), first));
        loop {
            for (_, f) in link.wait(1) {
                if f.id() != sdo.response_id() {
                    continue;
                }
                match sdo.handle_response(link.now_us(), f.data()) {
                    Step::Send(next) => link.send(CanFrame::full(sdo.request_id(), next)),
                    Step::SendBlock(frames) => {
                        for f in frames {
                            link.send(CanFrame::full(sdo.request_id(), f));
                        }
                    }
                    Step::Done(r, abort) => {
                        if let Some(a) = abort {
                            link.send(CanFrame::full(sdo.request_id(), a));
                        }
                        return r;
                    }
                    Step::Ignore => {}
                }
            }
            if let Some(Step::Done(r, abort)) = sdo.handle_timeout(link.now_us()) {
                if let Some(a) = abort {
                    link.send(CanFrame::full(sdo.request_id(), a));
                }
                return r;
            }
        }
    }

    /// Lets time pass (simulated or real) and returns the frames received meanwhile (none
    /// through the gateway).
    pub fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        match &mut self.transport {
            Transport::Bus { link, .. } => link.wait(ms),
            Transport::Gateway { .. } => {
                std::thread::sleep(std::time::Duration::from_millis(ms));
                Vec::new()
            }
        }
    }
}

impl Sdo for Client {
    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        match &mut self.transport {
            Transport::Bus { link, sdo } => {
                let f = sdo.upload(link.now_us(), index, sub);
                Client::run(link.as_mut(), sdo, f)
            }
            Transport::Gateway { ascii, .. } => ascii.upload(index, sub),
        }
    }

    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError> {
        match &mut self.transport {
            Transport::Bus { link, sdo } => {
                let f = sdo.download(link.now_us(), index, sub, data);
                Client::run(link.as_mut(), sdo, f).map(|_| ())
            }
            Transport::Gateway { ascii, .. } => ascii.download(index, sub, data),
        }
    }
}
