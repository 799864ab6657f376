//! The hand as the CLI talks to it: dictionary entries read and written by SDO, with every
//! failure in words.

use myohand_device::CanFrame;
use myohand_gateway::sdo_client::{SdoClient, SdoError, Step};

use crate::link::Link;

pub use myohand_gateway::access::{cli, Sdo, Value};

pub struct Client {
    pub link: Box<dyn Link>,
    pub node: u8,
    sdo: SdoClient,
}

impl Client {
    pub fn new(link: Box<dyn Link>, node: u8) -> Client {
        Client { link, node, sdo: SdoClient::new(node) }
    }

    /// Points the client at another node of the same link (its SDO channel and id).
    pub fn retarget(&mut self, node: u8) {
        let timeout = self.sdo.timeout_ms;
        self.node = node;
        self.sdo = SdoClient::new(node);
        self.sdo.timeout_ms = timeout;
    }

    pub fn timeout_ms(&self) -> u64 {
        self.sdo.timeout_ms
    }

    pub fn set_timeout_ms(&mut self, ms: u64) {
        self.sdo.timeout_ms = ms;
    }

    fn run(&mut self, first: [u8; 8]) -> Result<Vec<u8>, SdoError> {
        self.link.send(CanFrame::full(self.sdo.request_id(), first));
        loop {
            for (_, f) in self.link.wait(1) {
                if f.id() != self.sdo.response_id() {
                    continue;
                }
                match self.sdo.handle_response(self.link.now_us(), f.data()) {
                    Step::Send(next) => self.link.send(CanFrame::full(self.sdo.request_id(), next)),
                    Step::Done(r, abort) => {
                        if let Some(a) = abort {
                            self.link.send(CanFrame::full(self.sdo.request_id(), a));
                        }
                        return r;
                    }
                    Step::Ignore => {}
                }
            }
            if let Some(Step::Done(r, abort)) = self.sdo.handle_timeout(self.link.now_us()) {
                if let Some(a) = abort {
                    self.link.send(CanFrame::full(self.sdo.request_id(), a));
                }
                return r;
            }
        }
    }

    /// Lets time pass on the link (simulated or real).
    pub fn wait(&mut self, ms: u64) -> Vec<(u64, CanFrame)> {
        self.link.wait(ms)
    }
}

impl Sdo for Client {
    fn upload(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, SdoError> {
        let f = self.sdo.upload(self.link.now_us(), index, sub);
        self.run(f)
    }

    fn download(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), SdoError> {
        let f = self.sdo.download(self.link.now_us(), index, sub, data);
        self.run(f).map(|_| ())
    }
}
