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

/// The image's size before the calibration group (12 pages).
const OLD_NVM_SIZE: usize = 12 * PAGE_SIZE;

impl FileNvm {
    /// Opens (or creates, erased) the file; a file of the wrong size is refused, but for an
    /// image of the 12-page layout before the calibration's two pages, which is extended
    /// with them (erased: the calibration's defaults).
    pub fn open(path: &Path) -> anyhow::Result<FileNvm> {
        let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path)?;
        let mut image = Vec::new();
        file.read_to_end(&mut image)?;
        if image.is_empty() {
            image = vec![0xFF; NVM_SIZE];
            file.write_all(&image)?;
            file.sync_all()?;
        } else if image.len() == OLD_NVM_SIZE {
            image.resize(NVM_SIZE, 0xFF);
            file.seek(SeekFrom::Start(0))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_of_the_old_layout_gains_the_calibration_pages_erased_and_keeps_its_own() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("hand.nvm");
        let mut old = vec![0xFF; OLD_NVM_SIZE];
        old[..4].copy_from_slice(b"rec!");
        std::fs::write(&path, &old).unwrap();
        let mut n = FileNvm::open(&path).unwrap();
        let mut head = [0u8; 4];
        n.read(0, &mut head).unwrap();
        assert_eq!(&head, b"rec!", "the settings' pages kept");
        let mut tail = vec![0u8; NVM_SIZE - OLD_NVM_SIZE];
        n.read(OLD_NVM_SIZE, &mut tail).unwrap();
        assert!(tail.iter().all(|&b| b == 0xFF), "the new pages erased");
        assert_eq!(std::fs::metadata(&path).unwrap().len() as usize, NVM_SIZE, "and on the disk");
        // Any other size is still refused, and the file left as it was.
        std::fs::write(&path, [0u8; 100]).unwrap();
        assert!(FileNvm::open(&path).unwrap_err().to_string().contains("not a myohand NVM image"));
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 100);
    }
}
