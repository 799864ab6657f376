//! Storage on a microcontroller's NOR flash (`embedded-storage`), for
//! [`crate::storage::ParamStore`]: its pages and double words are the flash's own, from
//! `base` (the linker reserves [`crate::storage::NVM_PAGES`] pages there). A read the flash
//! refuses (the STM32G4's ECC on a torn double word) is [`NvmError::Ecc`]: the log skips it.

use embedded_storage::nor_flash::{NorFlash, ReadNorFlash};

use crate::storage::{NvmDevice, NvmError, NVM_SIZE, PAGE_SIZE, WRITE_SIZE};

/// NVM on flash pages from `base`.
#[derive(Debug)]
pub struct FlashNvm<F> {
    pub flash: F,
    base: u32,
}

impl<F: NorFlash> FlashNvm<F> {
    /// The flash's pages and program unit must be the store's.
    pub fn new(flash: F, base: u32) -> Option<FlashNvm<F>> {
        (F::ERASE_SIZE == PAGE_SIZE && WRITE_SIZE % F::WRITE_SIZE == 0).then_some(FlashNvm { flash, base })
    }
}

impl<F: NorFlash + ReadNorFlash> NvmDevice for FlashNvm<F> {
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), NvmError> {
        if offset + buf.len() > NVM_SIZE {
            return Err(NvmError::OutOfRange);
        }
        self.flash.read(self.base + offset as u32, buf).map_err(|_| NvmError::Ecc)
    }

    fn erase(&mut self, page: usize) -> Result<(), NvmError> {
        let from = self.base + (page * PAGE_SIZE) as u32;
        self.flash.erase(from, from + PAGE_SIZE as u32).map_err(|_| NvmError::Erase)
    }

    fn program(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError> {
        if offset + data.len() > NVM_SIZE {
            return Err(NvmError::OutOfRange);
        }
        self.flash.write(self.base + offset as u32, data).map_err(|_| NvmError::Write)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::{Group, ParamStore, MAX_PAYLOAD, NVM_PAGES};
    use embedded_storage::nor_flash::{ErrorType, NorFlashError, NorFlashErrorKind};

    /// NOR semantics as the STM32G4 has them: programming only clears bits, a double word is
    /// programmed once between erases, erase sets a page to 0xFF; a power cut after a number
    /// of operations tears the one it meets (a double word left with a bad ECC, which reads
    /// as an error).
    struct MockFlash {
        mem: Vec<u8>,
        ecc_bad: Vec<bool>,
        ops_left: Option<usize>,
        erases: usize,
    }
    #[derive(Debug)]
    struct Fail;
    impl NorFlashError for Fail {
        fn kind(&self) -> NorFlashErrorKind {
            NorFlashErrorKind::Other
        }
    }
    impl ErrorType for MockFlash {
        type Error = Fail;
    }
    impl MockFlash {
        fn op(&mut self) -> bool {
            match self.ops_left.as_mut() {
                Some(0) => false,
                Some(n) => {
                    *n -= 1;
                    true
                }
                None => true,
            }
        }
    }
    impl ReadNorFlash for MockFlash {
        const READ_SIZE: usize = 1;
        fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), Fail> {
            let (a, n) = (offset as usize, bytes.len());
            if (a / 8..(a + n).div_ceil(8)).any(|w| self.ecc_bad[w]) {
                return Err(Fail); // the ECC double-error the G4 flags
            }
            bytes.copy_from_slice(&self.mem[a..a + n]);
            Ok(())
        }
        fn capacity(&self) -> usize {
            self.mem.len()
        }
    }
    impl NorFlash for MockFlash {
        const WRITE_SIZE: usize = 8;
        const ERASE_SIZE: usize = PAGE_SIZE;
        fn erase(&mut self, from: u32, to: u32) -> Result<(), Fail> {
            assert_eq!(from as usize % PAGE_SIZE, 0);
            if !self.op() {
                return Err(Fail);
            }
            self.mem[from as usize..to as usize].fill(0xFF);
            self.ecc_bad[from as usize / 8..to as usize / 8].fill(false);
            self.erases += 1;
            Ok(())
        }
        fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), Fail> {
            assert_eq!(offset as usize % 8, 0);
            assert_eq!(bytes.len() % 8, 0);
            let torn = !self.op();
            for (k, word) in bytes.chunks(8).enumerate() {
                let a = offset as usize + 8 * k;
                assert!(self.mem[a..a + 8].iter().all(|&b| b == 0xFF), "a double word programmed twice");
                if torn && k == bytes.len() / 16 {
                    self.mem[a] &= word[0];
                    self.ecc_bad[a / 8] = true;
                    return Err(Fail);
                }
                self.mem[a..a + 8].copy_from_slice(word);
            }
            Ok(())
        }
    }

    fn flash() -> MockFlash {
        MockFlash {
            mem: vec![0xFF; NVM_PAGES * PAGE_SIZE],
            ecc_bad: vec![false; NVM_PAGES * PAGE_SIZE / 8],
            ops_left: None,
            erases: 0,
        }
    }

    #[test]
    fn records_survive_on_nor_flash_and_erase_only_when_a_page_is_full() {
        let mut s = ParamStore::new(FlashNvm::new(flash(), 0).unwrap());
        let mut out = [0u8; MAX_PAYLOAD];
        for i in 0..10u8 {
            s.save(Group::Application, &[i; 100]).unwrap();
            assert_eq!(s.load(Group::Application, &mut out), Some(100));
            assert_eq!(out[0], i);
        }
        // 100-byte payloads: 112-byte records, 18 to a page: one erase (the first) for ten.
        assert_eq!(s.device.flash.erases, 1);
    }

    #[test]
    fn a_power_cut_at_any_flash_operation_keeps_the_last_good_record() {
        for cut in 0..4 {
            for before in [1, 17, 18, 19] {
                let mut s = ParamStore::new(FlashNvm::new(flash(), 0).unwrap());
                for i in 0..before {
                    s.save(Group::Application, &[i as u8; 100]).unwrap();
                }
                s.device.flash.ops_left = Some(cut);
                let ok = s.save(Group::Application, &[0xAA; 100]).is_ok();
                s.device.flash.ops_left = None;
                let mut s = ParamStore::new(s.device);
                let mut out = [0u8; MAX_PAYLOAD];
                let n = s.load(Group::Application, &mut out).unwrap();
                let want = if ok { 0xAA } else { (before - 1) as u8 };
                assert_eq!(&out[..n], &[want; 100][..], "cut after {cut} operations, {before} records before");
            }
        }
    }
}
