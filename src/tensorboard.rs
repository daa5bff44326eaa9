//! TensorBoard's event files, written in the calling thread with every write checked: a
//! full disk or a vanished directory is an error naming the file, never a panic.
//!
//! An event file is a sequence of TFRecords — the data's length (u64, little-endian),
//! the masked CRC-32C of those 8 bytes, the data, the masked CRC-32C of the data — each
//! holding one `Event` protobuf: the first names the file version, the others carry a
//! `Summary` with a scalar (`simple_value`) or a PNG image at a step. The few fields
//! used are encoded here (field numbers from TensorFlow's `event.proto` and
//! `summary.proto`); `tests/train/events.rs` decodes the files independently.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

/// One event file, open for appending records.
pub struct EventWriter {
    file: BufWriter<std::fs::File>,
    path: PathBuf,
}

impl EventWriter {
    /// Creates a new event file in `dir`, named as TensorBoard expects
    /// (`events.out.tfevents.<seconds>.<host>.<pid>.0`), with its version record.
    pub fn create(dir: &Path) -> Result<Self> {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let name = format!(
            "events.out.tfevents.{:010}.{}.{}.0",
            now.as_secs(),
            hostname(),
            std::process::id()
        );
        let path = dir.join(name);
        let file = std::fs::File::create(&path)
            .with_context(|| format!("cannot create the event file {}", path.display()))?;
        let mut writer = Self {
            file: BufWriter::new(file),
            path,
        };
        let mut event = Vec::new();
        put_double(&mut event, 1, now.as_secs_f64());
        put_bytes(&mut event, 3, b"brain.Event:2");
        writer.record(&event)?;
        writer.flush()?;
        Ok(writer)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// A scalar `value` of `tag` at `step`.
    pub fn scalar(&mut self, tag: &str, step: usize, value: f32) -> Result<()> {
        let mut v = Vec::new();
        put_bytes(&mut v, 1, tag.as_bytes());
        put_key(&mut v, 2, 5);
        v.extend_from_slice(&value.to_le_bytes());
        self.summary(step, &v)
    }

    /// An RGB picture (row-major, 3 bytes a pixel) of `tag` at `step`, stored as PNG.
    pub fn image(
        &mut self,
        tag: &str,
        step: usize,
        rgb: &[u8],
        width: u32,
        height: u32,
    ) -> Result<()> {
        let png_bytes = crate::render::encode_png(rgb, width, height)
            .with_context(|| format!("cannot encode the picture {tag} ({width}×{height})"))?;
        let mut image = Vec::new();
        put_varint_field(&mut image, 1, u64::from(height));
        put_varint_field(&mut image, 2, u64::from(width));
        put_varint_field(&mut image, 3, 3);
        put_bytes(&mut image, 4, &png_bytes);
        let mut v = Vec::new();
        put_bytes(&mut v, 1, tag.as_bytes());
        put_bytes(&mut v, 4, &image);
        self.summary(step, &v)
    }

    /// Writes what is buffered to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.file
            .flush()
            .with_context(|| format!("cannot write the event file {}", self.path.display()))
    }

    /// An `Event` at `step` whose summary holds the one encoded `Summary.Value`.
    fn summary(&mut self, step: usize, value: &[u8]) -> Result<()> {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let mut summary = Vec::new();
        put_bytes(&mut summary, 1, value);
        let mut event = Vec::new();
        put_double(&mut event, 1, now.as_secs_f64());
        put_varint_field(&mut event, 2, step as u64);
        put_bytes(&mut event, 5, &summary);
        self.record(&event)
    }

    fn record(&mut self, data: &[u8]) -> Result<()> {
        let length = (data.len() as u64).to_le_bytes();
        let mut framed = Vec::with_capacity(data.len() + 16);
        framed.extend_from_slice(&length);
        framed.extend_from_slice(&masked_crc(&length).to_le_bytes());
        framed.extend_from_slice(data);
        framed.extend_from_slice(&masked_crc(data).to_le_bytes());
        self.file
            .write_all(&framed)
            .with_context(|| format!("cannot write the event file {}", self.path.display()))
    }
}

/// TFRecord's masked CRC-32C: rotated and offset, so that a CRC of data holding CRCs
/// stays well distributed.
fn masked_crc(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_key(buf: &mut Vec<u8>, field: u64, wire: u64) {
    put_varint(buf, (field << 3) | wire);
}

fn put_varint_field(buf: &mut Vec<u8>, field: u64, v: u64) {
    put_key(buf, field, 0);
    put_varint(buf, v);
}

fn put_double(buf: &mut Vec<u8>, field: u64, v: f64) {
    put_key(buf, field, 1);
    buf.extend_from_slice(&v.to_le_bytes());
}

fn put_bytes(buf: &mut Vec<u8>, field: u64, bytes: &[u8]) {
    put_key(buf, field, 2);
    put_varint(buf, bytes.len() as u64);
    buf.extend_from_slice(bytes);
}

/// This machine's name, as TensorBoard's own writers put it in the file name.
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most `buf.len()` bytes into the buffer it is given.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    match std::str::from_utf8(&buf[..end]) {
        Ok(name) if rc == 0 && !name.is_empty() => name.replace('/', "_"),
        _ => "localhost".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_and_its_mask_match_the_published_check_values() {
        // CRC-32C of "123456789" is 0xE3069283 (RFC 3720's check value).
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        // The mask of TensorFlow's crc32c.h, ((crc >> 15) | (crc << 17)) + 0xa282ead8,
        // of that value, worked out by hand.
        assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
    }

    #[test]
    fn varints_are_protobufs_base_128() {
        let mut b = Vec::new();
        put_varint(&mut b, 300);
        assert_eq!(b, [0xac, 0x02]);
        let mut b = Vec::new();
        put_varint_field(&mut b, 2, 1);
        assert_eq!(b, [0x10, 0x01]);
    }
}
