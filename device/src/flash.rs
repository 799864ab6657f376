//! Parameter storage on a microcontroller's NOR flash (`embedded-storage`), for
//! [`crate::storage::ParamStore`]: each bank of [`crate::storage::BANK_SIZE`] bytes lives on
//! its own erase page; a record always starts its bank, so the page is erased first, then
//! the record programmed (padded to the write size). A power cut during either leaves that
//! bank invalid (erased or half-programmed: its CRC fails) and the other bank good.
//!
//! Wear: the store writes alternate banks, so each page is erased every second save of its
//! group. STM32G4 flash endures 10,000 cycles: the usage statistics (one save per 15 min at
//! most, `0x2700:9`) erase their pages at most 48 times per 24 h of use, 208 days of round-
//! the-clock use per 10,000; spread over more pages (a log) before a product ships.

use embedded_storage::nor_flash::{NorFlash, ReadNorFlash};

use crate::storage::{NvmDevice, NvmError, BANK_SIZE};

/// NVM on flash pages from `base` (the linker reserves `GROUPS x 2` pages there).
#[derive(Debug)]
pub struct FlashNvm<F> {
    pub flash: F,
    base: u32,
}

impl<F: NorFlash> FlashNvm<F> {
    /// Banks must fit their pages: `F::ERASE_SIZE >= BANK_SIZE`.
    pub fn new(flash: F, base: u32) -> Option<FlashNvm<F>> {
        (F::ERASE_SIZE >= BANK_SIZE && BANK_SIZE % F::WRITE_SIZE == 0).then_some(FlashNvm { flash, base })
    }

    fn addr(&self, offset: usize) -> u32 {
        self.base + ((offset / BANK_SIZE) * F::ERASE_SIZE + offset % BANK_SIZE) as u32
    }
}

impl<F: NorFlash + ReadNorFlash> NvmDevice for FlashNvm<F> {
    fn read(&mut self, offset: usize, buf: &mut [u8]) {
        let a = self.addr(offset);
        if self.flash.read(a, buf).is_err() {
            buf.fill(0xFF); // unreadable reads as erased: its record's CRC fails
        }
    }

    fn write(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError> {
        if offset % BANK_SIZE != 0 || data.len() > BANK_SIZE {
            return Err(NvmError::Write); // the store only ever rewrites whole banks
        }
        let page = self.addr(offset);
        self.flash.erase(page, page + F::ERASE_SIZE as u32).map_err(|_| NvmError::Write)?;
        let mut chunk = [0xFFu8; 64];
        let step = chunk.len() - chunk.len() % F::WRITE_SIZE;
        for (i, part) in data.chunks(step).enumerate() {
            let len = part.len().div_ceil(F::WRITE_SIZE) * F::WRITE_SIZE;
            chunk[..len].fill(0xFF);
            chunk[..part.len()].copy_from_slice(part);
            self.flash.write(page + (i * step) as u32, &chunk[..len]).map_err(|_| NvmError::Write)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::{Group, ParamStore, GROUPS};
    use embedded_storage::nor_flash::{ErrorType, NorFlashError, NorFlashErrorKind};

    const PAGE: usize = 2048;

    /// NOR semantics: programming only clears bits, erase sets a page to 0xFF; a power cut
    /// after a number of program/erase operations.
    struct MockFlash {
        mem: Vec<u8>,
        ops_left: Option<usize>,
        erases: usize,
    }
    #[derive(Debug)]
    struct Cut;
    impl NorFlashError for Cut {
        fn kind(&self) -> NorFlashErrorKind {
            NorFlashErrorKind::Other
        }
    }
    impl ErrorType for MockFlash {
        type Error = Cut;
    }
    impl MockFlash {
        fn op(&mut self) -> Result<(), Cut> {
            match self.ops_left.as_mut() {
                Some(0) => Err(Cut),
                Some(n) => {
                    *n -= 1;
                    Ok(())
                }
                None => Ok(()),
            }
        }
    }
    impl ReadNorFlash for MockFlash {
        const READ_SIZE: usize = 1;
        fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), Cut> {
            bytes.copy_from_slice(&self.mem[offset as usize..offset as usize + bytes.len()]);
            Ok(())
        }
        fn capacity(&self) -> usize {
            self.mem.len()
        }
    }
    impl NorFlash for MockFlash {
        const WRITE_SIZE: usize = 8;
        const ERASE_SIZE: usize = PAGE;
        fn erase(&mut self, from: u32, to: u32) -> Result<(), Cut> {
            self.op()?;
            assert_eq!(from as usize % PAGE, 0);
            self.mem[from as usize..to as usize].fill(0xFF);
            self.erases += 1;
            Ok(())
        }
        fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), Cut> {
            assert_eq!(offset as usize % 8, 0);
            assert_eq!(bytes.len() % 8, 0);
            self.op()?;
            for (i, b) in bytes.iter().enumerate() {
                let m = &mut self.mem[offset as usize + i];
                assert_eq!(*m & b, *b, "programming a 0 bit back to 1 needs an erase");
                *m &= b;
            }
            Ok(())
        }
    }

    fn flash() -> MockFlash {
        MockFlash { mem: vec![0xFF; GROUPS * 2 * PAGE], ops_left: None, erases: 0 }
    }

    #[test]
    fn records_survive_on_nor_flash_with_erase_before_write() {
        let mut s = ParamStore::new(FlashNvm::new(flash(), 0).unwrap());
        let mut out = [0u8; BANK_SIZE];
        for i in 0..5u8 {
            s.save(Group::Application, &[i; 100]).unwrap();
            assert_eq!(s.load(Group::Application, &mut out), Some(100));
            assert_eq!(out[0], i);
        }
        assert_eq!(s.device.flash.erases, 5, "one page erase per save");
    }

    #[test]
    fn a_power_cut_at_any_flash_operation_keeps_the_last_good_record() {
        for cut in 0..4 {
            let mut s = ParamStore::new(FlashNvm::new(flash(), 0).unwrap());
            s.save(Group::Communication, b"good parameters").unwrap();
            s.device.flash.ops_left = Some(cut);
            let ok = s.save(Group::Communication, &[0xAA; 90]).is_ok();
            s.device.flash.ops_left = None;
            let mut out = [0u8; BANK_SIZE];
            let n = s.load(Group::Communication, &mut out).unwrap();
            if ok {
                assert_eq!(&out[..n], &[0xAA; 90][..]);
            } else {
                assert_eq!(&out[..n], b"good parameters", "cut after {cut} operations");
            }
        }
    }
}
