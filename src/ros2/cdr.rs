//! CDR, the payload encoding of ROS 2 over Zenoh: XCDR1 little endian, a 4-byte header
//! `00 01 00 00`, then the fields in declaration order, each primitive aligned to its size
//! counted from the end of the header; a string is its length in bytes including a NUL
//! (u32), the bytes and the NUL; a sequence is its length (u32), then its elements; a
//! nested message is its fields in place.
//!
//! [`CdrReader`] is strict, as every decoder of the service is: a wrong header, a length
//! beyond the payload, a string without its NUL or not UTF-8, and data after the last field
//! (beyond the padding to 4 bytes) are refused with the offset they were found at.

/// The encapsulation header: CDR, little endian, no options.
pub const HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a payload cannot be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The payload does not start with [`HEADER`].
    #[error("not a little-endian CDR payload (header {0:02x?}, expected 00 01 00 00)")]
    Header(Vec<u8>),
    /// The payload ends inside a field.
    #[error("the payload ends inside field {field} (byte {offset})")]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// Its offset in the payload.
        offset: usize,
    },
    /// A string is not NUL-terminated or not UTF-8.
    #[error("field {field} (byte {offset}) is not a NUL-terminated UTF-8 string")]
    BadString {
        /// The field.
        field: &'static str,
        /// Its offset.
        offset: usize,
    },
    /// A boolean is neither 0 nor 1.
    #[error("field {field} (byte {offset}) is not a boolean (0 or 1)")]
    BadBool {
        /// The field.
        field: &'static str,
        /// Its offset.
        offset: usize,
    },
    /// Bytes follow the last field.
    #[error("{0} bytes follow the last field")]
    Trailing(usize),
}

/// Writes a CDR payload.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::with_capacity(64)
    }
}

impl CdrWriter {
    /// A payload of about `capacity` bytes, its header written.
    pub fn with_capacity(capacity: usize) -> Self {
        let mut buf = Vec::with_capacity(capacity + HEADER.len());
        buf.extend_from_slice(&HEADER);
        Self { buf }
    }

    fn align(&mut self, n: usize) {
        while (self.buf.len() - HEADER.len()) % n != 0 {
            self.buf.push(0);
        }
    }

    /// `bool`: one byte, 0 or 1.
    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.buf.push(u8::from(v));
        self
    }

    /// `uint32`.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// `uint64`.
    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// `float64`.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    fn len(&mut self, n: usize) {
        // the station's messages are bounded far below 4 GiB (`MAX_CYCLE_BYTES`)
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// `string`.
    pub fn string(&mut self, v: &str) -> &mut Self {
        self.len(v.len() + 1);
        self.buf.extend_from_slice(v.as_bytes());
        self.buf.push(0);
        self
    }

    /// `float64[]`.
    pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
        self.len(v.len());
        if !v.is_empty() {
            self.align(8);
        }
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
        self
    }

    /// `string[]`.
    pub fn strings<S: AsRef<str>>(&mut self, v: &[S]) -> &mut Self {
        self.len(v.len());
        for s in v {
            self.string(s.as_ref());
        }
        self
    }

    /// The payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads a CDR payload field by field.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    /// A reader after the header (refused unless it is [`HEADER`]).
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < HEADER.len() || buf[..2] != HEADER[..2] {
            return Err(CdrError::Header(buf.iter().take(4).copied().collect()));
        }
        Ok(Self {
            buf,
            at: HEADER.len(),
        })
    }

    fn align(&mut self, n: usize) {
        let rel = self.at - HEADER.len();
        self.at += (n - rel % n) % n;
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|e| *e <= self.buf.len())
            .ok_or(CdrError::Truncated {
                field,
                offset: self.at,
            })?;
        let bytes = &self.buf[self.at..end];
        self.at = end;
        Ok(bytes)
    }

    /// `bool`.
    pub fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        let offset = self.at;
        match self.take(1, field)?[0] {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(CdrError::BadBool { field, offset }),
        }
    }

    /// `uint32`.
    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.align(4);
        let b = self.take(4, field)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// `uint64`.
    pub fn u64(&mut self, field: &'static str) -> Result<u64, CdrError> {
        self.align(8);
        let b = self.take(8, field)?;
        Ok(u64::from_le_bytes(b.try_into().unwrap_or_default()))
    }

    /// `float64`.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_bits(self.u64(field)?))
    }

    /// `string`.
    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let n = self.u32(field)? as usize;
        let offset = self.at;
        let bytes = self.take(n, field)?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text)
                .map(str::to_string)
                .map_err(|_| CdrError::BadString { field, offset }),
            _ => Err(CdrError::BadString { field, offset }),
        }
    }

    /// `float64[]` (its length checked against the payload before anything is allocated).
    pub fn f64s(&mut self, field: &'static str) -> Result<Vec<f64>, CdrError> {
        let n = self.u32(field)? as usize;
        if n == 0 {
            return Ok(Vec::new());
        }
        self.align(8);
        let bytes = self.take(n.saturating_mul(8), field)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap_or_default()))
            .collect())
    }

    /// `string[]`.
    pub fn strings(&mut self, field: &'static str) -> Result<Vec<String>, CdrError> {
        let n = self.u32(field)? as usize;
        // every string takes at least 5 bytes
        if n.saturating_mul(5) > self.buf.len() - self.at {
            return Err(CdrError::Truncated {
                field,
                offset: self.at,
            });
        }
        (0..n).map(|_| self.string(field)).collect()
    }

    /// Ends the payload: only the padding to a multiple of 4 bytes may follow.
    pub fn finish(self) -> Result<(), CdrError> {
        let rest = &self.buf[self.at..];
        if rest.len() < 4 && rest.iter().all(|b| *b == 0) {
            Ok(())
        } else {
            Err(CdrError::Trailing(rest.len()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `std_msgs/msg/String { data: "hi" }` as every ROS 2 middleware writes it.
    #[test]
    fn a_string_message_is_the_standard_bytes() {
        let mut w = CdrWriter::default();
        w.string("hi");
        assert_eq!(w.finish(), [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]);
    }

    #[test]
    fn doubles_align_to_eight_from_the_end_of_the_header() {
        let mut w = CdrWriter::default();
        w.bool(true).f64s(&[1.5]).u64(7);
        let bytes = w.finish();
        // bool, pad 3, length 1 (u32), the double at offset 8 of the body, the u64 at 16
        let body = [
            1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xf8, 0x3f, 7, 0, 0, 0, 0, 0, 0, 0,
        ];
        assert_eq!(&bytes[4..], &body);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert!(r.bool("b").unwrap());
        assert_eq!(r.f64s("a").unwrap(), [1.5]);
        assert_eq!(r.u64("n").unwrap(), 7);
        r.finish().unwrap();
    }

    #[test]
    fn malformed_payloads_are_refused() {
        assert!(matches!(
            CdrReader::new(&[0, 0, 0, 0]),
            Err(CdrError::Header(_))
        ));
        let huge = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0x7f];
        assert!(matches!(
            CdrReader::new(&huge).unwrap().f64s("a"),
            Err(CdrError::Truncated { .. })
        ));
        let no_nul = [0, 1, 0, 0, 2, 0, 0, 0, b'h', b'i'];
        assert!(matches!(
            CdrReader::new(&no_nul).unwrap().string("s"),
            Err(CdrError::BadString { .. })
        ));
        let trailing = [0, 1, 0, 0, 1, 0, 0, 0, 9];
        let mut r = CdrReader::new(&trailing).unwrap();
        r.bool("b").unwrap();
        assert!(r.finish().is_err());
    }
}
