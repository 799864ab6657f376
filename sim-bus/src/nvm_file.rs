//! Non-volatile memory in a file, for the simulated hand: stored parameters survive restarts.
//! NOR semantics as the flash has them (pages erased to ones, double words programmed once);
//! every operation goes to the file and is synced before it counts as done.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use myohand_device::storage::{NvmDevice, NvmError, NVM_PAGES, NVM_SIZE, PAGE_SIZE, WRITE_SIZE};

#[derive(Debug)]
pub struct FileNvm {
    file: File,
    image: Vec<u8>,
}

impl FileNvm {
    /// Opens (or creates, erased) the file; a file of the wrong size is refused.
    pub fn open(path: &Path) -> anyhow::Result<FileNvm> {
        let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path)?;
        let mut image = Vec::new();
        file.read_to_end(&mut image)?;
        if image.is_empty() {
            image = vec![0xFF; NVM_SIZE];
            file.write_all(&image)?;
            file.sync_all()?;
        } else if image.len() != NVM_SIZE {
            anyhow::bail!(
                "{} is {} bytes, not a myohand NVM image ({NVM_SIZE} bytes): move it away or pass another --nvm",
                path.display(),
                image.len()
            );
        }
        Ok(FileNvm { file, image })
    }

    fn put(&mut self, offset: usize, data: &[u8]) -> std::io::Result<()> {
        self.file.seek(SeekFrom::Start(offset as u64))?;
        self.file.write_all(data)?;
        self.file.sync_data()
    }
}

impl NvmDevice for FileNvm {
    fn read(&mut self, offset: usize, buf: &mut [u8]) -> Result<(), NvmError> {
        let end = offset.checked_add(buf.len()).filter(|&e| e <= self.image.len()).ok_or(NvmError::OutOfRange)?;
        buf.copy_from_slice(&self.image[offset..end]);
        Ok(())
    }

    fn erase(&mut self, page: usize) -> Result<(), NvmError> {
        if page >= NVM_PAGES {
            return Err(NvmError::Erase);
        }
        let at = page * PAGE_SIZE;
        self.put(at, &[0xFF; PAGE_SIZE]).map_err(|_| NvmError::Erase)?;
        self.image[at..at + PAGE_SIZE].fill(0xFF);
        Ok(())
    }

    fn program(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError> {
        let end = offset.checked_add(data.len()).filter(|&e| e <= self.image.len()).ok_or(NvmError::OutOfRange)?;
        if offset % WRITE_SIZE != 0
            || data.len() % WRITE_SIZE != 0
            || self.image[offset..end].iter().any(|&b| b != 0xFF)
        {
            return Err(NvmError::Write);
        }
        self.put(offset, data).map_err(|_| NvmError::Write)?;
        self.image[offset..end].copy_from_slice(data);
        Ok(())
    }
}
