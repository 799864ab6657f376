//! Non-volatile memory in a file, for the simulated hand: stored parameters survive restarts.
//! Every write goes to the file and is synced before it counts as done.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use myohand_device::storage::{NvmDevice, NvmError, NVM_SIZE};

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
}

impl NvmDevice for FileNvm {
    fn read(&mut self, offset: usize, buf: &mut [u8]) {
        let end = (offset + buf.len()).min(self.image.len());
        let n = end.saturating_sub(offset);
        buf[..n].copy_from_slice(&self.image[offset..end]);
        buf[n..].fill(0xFF);
    }

    fn write(&mut self, offset: usize, data: &[u8]) -> Result<(), NvmError> {
        if offset + data.len() > self.image.len() {
            return Err(NvmError::Write);
        }
        let io = (|| -> std::io::Result<()> {
            self.file.seek(SeekFrom::Start(offset as u64))?;
            self.file.write_all(data)?;
            self.file.sync_data()
        })();
        io.map_err(|_| NvmError::Write)?;
        self.image[offset..offset + data.len()].copy_from_slice(data);
        Ok(())
    }
}
