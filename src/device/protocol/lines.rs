//! The byte stream cut into lines, with the length cap and resynchronisation after an over-long line.

use super::*;

/// Cuts a byte stream into lines of at most [`MAX_LINE`] bytes.
///
/// An over-long line is reported once as [`DecodeError::TooLong`] and its bytes are skipped up
/// to the next `\n`, so one bad line never desynchronises the stream.
#[derive(Debug, Default)]
pub struct LineBuffer {
    buf: Vec<u8>,
    overflow: bool,
}

impl LineBuffer {
    pub fn new() -> LineBuffer {
        LineBuffer::default()
    }

    /// Feeds bytes; calls `out` with each complete line (without the `\n`) or a length error.
    pub fn push(&mut self, bytes: &[u8], mut out: impl FnMut(Result<&[u8], DecodeError>)) {
        for &b in bytes {
            if b == b'\n' {
                if self.overflow {
                    self.overflow = false;
                } else {
                    out(Ok(&self.buf));
                }
                self.buf.clear();
            } else if !self.overflow {
                if self.buf.len() + 1 >= MAX_LINE {
                    self.overflow = true;
                    self.buf.clear();
                    out(Err(DecodeError::TooLong));
                } else {
                    self.buf.push(b);
                }
            }
        }
    }
}
