//! The socketcand protocol (raw mode), server side: what python-can's `socketcand` interface
//! speaks. A sans-I/O codec for one client, and a TCP listener shell.
//!
//! Server `< hi >`; client `< open CHANNEL >`, server `< ok >`; client `< rawmode >`, server
//! `< ok >`; then frames both ways: from the bus `< frame ID SECONDS.MICROS HEXDATA >`, from
//! the client `< send ID LEN B0 B1 ... >` (hex). Malformed client text is answered with
//! `< error ... >` and skipped; it never stops the session.

use myohand_wire::CanFrame;

/// What the codec asks the shell to do.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Action {
    /// Write this text to the client.
    Reply(String),
    /// Put this frame on the bus.
    Send(CanFrame),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Opening,
    Opened,
    Raw,
}

/// One client's session.
#[derive(Debug)]
pub struct Session {
    phase: Phase,
    buf: String,
    pub channel: String,
}

/// Longest command a client may send before it is discarded.
const MAX_COMMAND: usize = 256;

impl Default for Session {
    fn default() -> Self {
        Session::new()
    }
}

impl Session {
    pub fn new() -> Session {
        Session { phase: Phase::Opening, buf: String::new(), channel: String::new() }
    }

    /// The greeting the server sends when a client connects.
    pub fn greeting() -> &'static str {
        "< hi >"
    }

    /// Is the client in raw mode (frames flow)?
    pub fn raw(&self) -> bool {
        self.phase == Phase::Raw
    }

    /// Feeds bytes received from the client.
    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<Action>) {
        self.buf.push_str(&String::from_utf8_lossy(bytes));
        loop {
            let Some(start) = self.buf.find('<') else {
                self.buf.clear();
                return;
            };
            let Some(end) = self.buf[start..].find('>') else {
                if self.buf.len() - start > MAX_COMMAND {
                    self.buf.clear();
                    out.push(Action::Reply("< error command too long >".into()));
                } else if start > 0 {
                    self.buf.drain(..start);
                }
                return;
            };
            let cmd: String = self.buf[start + 1..start + end].trim().to_string();
            self.buf.drain(..start + end + 1);
            self.command(&cmd, out);
        }
    }

    fn command(&mut self, cmd: &str, out: &mut Vec<Action>) {
        let mut words = cmd.split_whitespace();
        match (self.phase, words.next()) {
            (Phase::Opening, Some("open")) => {
                self.channel = words.next().unwrap_or("").to_string();
                self.phase = Phase::Opened;
                out.push(Action::Reply("< ok >".into()));
            }
            (Phase::Opened, Some("rawmode")) => {
                self.phase = Phase::Raw;
                out.push(Action::Reply("< ok >".into()));
            }
            (Phase::Raw, Some("send")) => match parse_send(words) {
                Some(f) => out.push(Action::Send(f)),
                None => out.push(Action::Reply(format!("< error bad send '{cmd}' >"))),
            },
            (_, Some("echo")) => out.push(Action::Reply("< echo >".into())),
            _ => out.push(Action::Reply(format!("< error unexpected '{cmd}' >"))),
        }
    }
}

fn parse_send<'a>(mut words: impl Iterator<Item = &'a str>) -> Option<CanFrame> {
    let id = u16::from_str_radix(words.next()?, 16).ok()?;
    let len = usize::from_str_radix(words.next()?, 16).ok()?;
    let data: Vec<u8> = words.map(|w| u8::from_str_radix(w, 16)).collect::<Result<_, _>>().ok()?;
    if data.len() != len {
        return None;
    }
    CanFrame::new(id, &data)
}

/// A frame from the bus, as the client reads it.
pub fn frame_text(frame: &CanFrame, t_us: u64) -> String {
    let data = hex::encode_upper(frame.data());
    format!("< frame {:03X} {}.{:06} {} >", frame.id(), t_us / 1_000_000, t_us % 1_000_000, data)
}

/// Parses one `frame ID SECONDS.MICROS HEXDATA` message (without the angle brackets).
pub fn parse_frame_message(msg: &str) -> Option<CanFrame> {
    let w: Vec<&str> = msg.split_whitespace().collect();
    let ["frame", id, _t, rest @ ..] = w.as_slice() else { return None };
    let data = hex::decode(rest.concat()).ok()?;
    CanFrame::new(u16::from_str_radix(id, 16).ok()?, &data)
}

/// The client side: a [`crate::canbus::CanBus`] over a socketcand server (this crate's
/// `myohand-sim --socketcand`, or socketcand on a Linux box with a CAN interface).
pub struct Client {
    stream: std::net::TcpStream,
    buf: String,
    start: std::time::Instant,
    queue: std::collections::VecDeque<CanFrame>,
}

impl Client {
    pub fn connect(addr: &str, channel: &str) -> Result<Client, crate::canbus::BusError> {
        use std::io::{Error, ErrorKind, Read, Write};
        let down = |e: Error| {
            crate::canbus::BusError::Io(Error::new(
                e.kind(),
                format!("cannot reach socketcand at {addr}: {e} (is `myohand-sim --socketcand {addr}` running?)"),
            ))
        };
        let mut stream = std::net::TcpStream::connect(addr).map_err(down)?;
        stream.set_nodelay(true)?;
        stream.set_read_timeout(Some(std::time::Duration::from_secs(2)))?;
        let expect = |stream: &mut std::net::TcpStream, what: &str| -> std::io::Result<()> {
            let mut b = [0u8; 256];
            let n = stream.read(&mut b)?;
            let got = String::from_utf8_lossy(&b[..n]).to_string();
            if got.contains(what) {
                Ok(())
            } else {
                Err(Error::new(ErrorKind::InvalidData, format!("socketcand at {addr} said `{got}`, expected `{what}`")))
            }
        };
        expect(&mut stream, "< hi >")?;
        stream.write_all(format!("< open {channel} >").as_bytes())?;
        expect(&mut stream, "< ok >")?;
        stream.write_all(b"< rawmode >")?;
        expect(&mut stream, "< ok >")?;
        stream.set_nonblocking(true)?;
        Ok(Client { stream, buf: String::new(), start: std::time::Instant::now(), queue: Default::default() })
    }

    fn parse_buffer(&mut self) {
        while let (Some(a), Some(z)) = (self.buf.find('<'), self.buf.find('>')) {
            if z < a {
                self.buf.drain(..=z);
                continue;
            }
            if let Some(f) = parse_frame_message(&self.buf[a + 1..z]) {
                self.queue.push_back(f);
            }
            self.buf.drain(..=z);
        }
        if self.buf.len() > 4 * MAX_COMMAND {
            self.buf.clear(); // a server that never closes its messages
        }
    }
}

impl crate::canbus::CanBus for Client {
    fn send(&mut self, frame: &CanFrame) -> Result<(), crate::canbus::BusError> {
        use std::io::Write;
        let bytes: Vec<String> = frame.data().iter().map(|b| format!("{b:x}")).collect();
        let text = format!("< send {:03X} {:X} {} >", frame.id(), frame.len(), bytes.join(" "));
        // Non-blocking stream: a full send buffer is waited out for up to 10 ms before the
        // message is refused; once part of it is out, the rest must follow (a torn message
        // would garble the next), for up to 2 s.
        let mut rest = text.as_bytes();
        let start = std::time::Instant::now();
        while !rest.is_empty() {
            match self.stream.write(rest) {
                Ok(0) => return Err(crate::canbus::BusError::Closed),
                Ok(n) => rest = &rest[n..],
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    use std::os::fd::AsFd;
                    let torn = rest.len() < text.len();
                    let limit = std::time::Duration::from_millis(if torn { 2000 } else { 10 });
                    let left = limit.saturating_sub(start.elapsed());
                    if left.is_zero()
                        || !crate::canbus::wait_ready(self.stream.as_fd(), nix::poll::PollFlags::POLLOUT, left)?
                    {
                        return Err(if torn {
                            crate::canbus::BusError::Io(std::io::Error::new(
                                std::io::ErrorKind::TimedOut,
                                "socketcand stopped reading in the middle of a message",
                            ))
                        } else {
                            crate::canbus::BusError::QueueFull
                        });
                    }
                }
                Err(e) => return Err(crate::canbus::BusError::Io(e)),
            }
        }
        Ok(())
    }

    fn recv(
        &mut self,
        timeout: std::time::Duration,
    ) -> Result<Option<crate::canbus::Received>, crate::canbus::BusError> {
        use std::io::Read;
        let end = std::time::Instant::now() + timeout;
        loop {
            if let Some(f) = self.queue.pop_front() {
                let at_us = self.start.elapsed().as_micros() as u64;
                return Ok(Some(crate::canbus::Received { at_us, event: crate::canbus::BusEvent::Frame(f) }));
            }
            let mut b = [0u8; 4096];
            match self.stream.read(&mut b) {
                Ok(0) => return Err(crate::canbus::BusError::Closed),
                Ok(n) => {
                    self.buf.push_str(&String::from_utf8_lossy(&b[..n]));
                    self.parse_buffer();
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    // The stream is non-blocking: wait with ppoll (µs-exact; SO_RCVTIMEO is
                    // rounded up to whole jiffies). A zero timeout never sleeps.
                    use std::os::fd::AsFd;
                    let left = end.saturating_duration_since(std::time::Instant::now());
                    if self.queue.is_empty()
                        && (left.is_zero()
                            || !crate::canbus::wait_ready(self.stream.as_fd(), nix::poll::PollFlags::POLLIN, left)?)
                    {
                        return Ok(None);
                    }
                }
                Err(e) => return Err(crate::canbus::BusError::Io(e)),
            }
        }
    }

    fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(s: &mut Session, text: &str) -> Vec<Action> {
        let mut out = vec![];
        s.receive(text.as_bytes(), &mut out);
        out
    }

    #[test]
    fn a_session_opens_then_goes_raw_then_sends() {
        let mut s = Session::new();
        assert_eq!(run(&mut s, "< open vcan0 >"), vec![Action::Reply("< ok >".into())]);
        assert_eq!(s.channel, "vcan0");
        assert_eq!(run(&mut s, "< rawmode >"), vec![Action::Reply("< ok >".into())]);
        assert_eq!(
            run(&mut s, "< send 610 8 40 0 10 0 0 0 0 0 >"),
            vec![Action::Send(CanFrame::new(0x610, &[0x40, 0, 0x10, 0, 0, 0, 0, 0]).unwrap())]
        );
    }

    #[test]
    fn commands_split_across_reads_are_reassembled() {
        let mut s = Session::new();
        run(&mut s, "< open can0 >< rawmode >");
        assert!(run(&mut s, "< send 7").is_empty());
        assert_eq!(run(&mut s, "1 1 5 >"), vec![Action::Send(CanFrame::new(0x71, &[5]).unwrap())]);
    }

    #[test]
    fn malformed_sends_are_answered_with_an_error_and_skipped() {
        let mut s = Session::new();
        run(&mut s, "< open can0 >< rawmode >");
        for bad in
            ["< send >", "< send 800 0 >", "< send 10 2 1 >", "< send 10 9 1 2 3 4 5 6 7 8 9 >", "< send zz 1 1 >"]
        {
            let out = run(&mut s, bad);
            assert!(matches!(&out[..], [Action::Reply(r)] if r.starts_with("< error")), "{bad}: {out:?}");
        }
        assert_eq!(run(&mut s, "< send 10 0 >"), vec![Action::Send(CanFrame::new(0x10, &[]).unwrap())]);
    }

    #[test]
    fn frames_are_formatted_as_python_can_parses_them() {
        let f = CanFrame::new(0x590, &[0x43, 0x00, 0x10, 0x00, 0x00, 0x00, 0x00, 0x00]).unwrap();
        assert_eq!(frame_text(&f, 1_500_000), "< frame 590 1.500000 4300100000000000 >");
    }
}
