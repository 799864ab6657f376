//! CAN bit timing: how long a classic frame occupies the bus, stuff bits included.

/// CRC-15 of CAN (polynomial 0x4599) over a bit sequence. Hand-written: the CAN CRC runs over
/// 19 + 8n bits, not whole bytes, and the `crc` crate digests bytes.
fn crc15(bits: &[bool]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bits {
        let next = b ^ ((crc >> 14) & 1 == 1);
        crc = (crc << 1) & 0x7FFF;
        if next {
            crc ^= 0x4599;
        }
    }
    crc
}

/// Bits on the wire of a standard-id data frame: SOF to the end of the interframe space,
/// with the stuff bits the frame's actual content needs.
pub fn frame_bits(id: u16, data: &[u8]) -> u32 {
    let mut bits: heapless_bits::Bits = heapless_bits::Bits::new();
    bits.push(false); // SOF
    for i in (0..11).rev() {
        bits.push((id >> i) & 1 == 1);
    }
    bits.push(false); // RTR
    bits.push(false); // IDE
    bits.push(false); // r0
    let dlc = data.len() as u8;
    for i in (0..4).rev() {
        bits.push((dlc >> i) & 1 == 1);
    }
    for &byte in data {
        for i in (0..8).rev() {
            bits.push((byte >> i) & 1 == 1);
        }
    }
    let crc = crc15(bits.as_slice());
    for i in (0..15).rev() {
        bits.push((crc >> i) & 1 == 1);
    }
    // Stuffing: after five equal bits a complement is inserted (and counts towards the next run).
    let mut stuffed = 0u32;
    let mut run = 0;
    let mut last = None;
    for &b in bits.as_slice() {
        if Some(b) == last {
            run += 1;
        } else {
            run = 1;
            last = Some(b);
        }
        if run == 5 {
            stuffed += 1;
            last = Some(!b);
            run = 1;
        }
    }
    // CRC delimiter, ACK slot, ACK delimiter, EOF (7), interframe space (3).
    bits.len() as u32 + stuffed + 13
}

/// Nanoseconds a frame occupies a bus at `bitrate` bit/s.
pub fn frame_time_ns(id: u16, data: &[u8], bitrate: u32) -> u64 {
    frame_bits(id, data) as u64 * 1_000_000_000 / bitrate as u64
}

mod heapless_bits {
    /// A fixed bit buffer (a frame before stuffing has at most 98 bits).
    pub struct Bits {
        b: [bool; 128],
        n: usize,
    }
    impl Bits {
        pub fn new() -> Bits {
            Bits { b: [false; 128], n: 0 }
        }
        pub fn push(&mut self, v: bool) {
            self.b[self.n] = v;
            self.n += 1;
        }
        pub fn as_slice(&self) -> &[bool] {
            &self.b[..self.n]
        }
        pub fn len(&self) -> usize {
            self.n
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_lengths_lie_between_the_unstuffed_and_worst_case_bounds() {
        // Unstuffed: 47 + 8n bits; worst case stuffing adds (34 + 8n - 1) / 4.
        for n in 0..=8usize {
            for (id, fill) in [(0x000u16, 0x00u8), (0x7FF, 0xFF), (0x555, 0x55), (0x123, 0x3C)] {
                let bits = frame_bits(id, &vec![fill; n]);
                let min = 47 + 8 * n as u32;
                let max = min + (34 + 8 * n as u32 - 1) / 4;
                assert!(bits >= min && bits <= max, "id {id:03X} n {n}: {bits} not in {min}..={max}");
            }
        }
    }

    #[test]
    fn zeros_need_stuffing_alternating_bits_do_not() {
        assert!(frame_bits(0x000, &[0; 8]) > frame_bits(0x555, &[0x55; 8]));
    }

    #[test]
    fn at_1_mbit_an_8_byte_frame_takes_about_a_tenth_of_a_millisecond() {
        let t = frame_time_ns(0x181, &[0x12, 0x34, 0x56, 0x78, 0x9A, 0xBC, 0xDE, 0xF0], 1_000_000);
        assert!((111_000..=135_000).contains(&t), "{t}");
    }
}
