//! Plain CDR (OMG XCDR1), the encoding ROS 2 puts on the wire through Fast-DDS and Cyclone DDS,
//! that rmw_zenoh publishes and rosbag2 stores (MCAP `message_encoding` `cdr`).
//!
//! A payload starts with a 4-byte encapsulation header: two bytes naming the representation
//! (`00 00` big-endian CDR, `00 01` little-endian CDR) and two option bytes. Every primitive is
//! aligned to its own size (at most 8) counted from the byte after that header. Strings are a
//! `u32` length that includes the trailing NUL, the bytes, then the NUL; sequences are a `u32`
//! element count then the elements; fixed-size arrays carry no count.

use thiserror::Error;

/// Byte order of a CDR payload, named by its encapsulation header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Endian {
    Little,
    Big,
}

/// Length of the encapsulation header; alignment counts from the byte after it.
pub const HEADER_LEN: usize = 4;

/// Trailing bytes a decoder tolerates after a whole message: writers may pad the payload to a
/// multiple of 4 (Fast-DDS does), never more.
pub const MAX_TRAILING_PADDING: usize = 3;

/// Why a payload could not be decoded. Offsets count from the start of the payload, header
/// included, so they point at the byte in a hex dump.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrError {
    #[error("CDR payload truncated: {needed} more byte(s) needed at offset {offset}")]
    Truncated { offset: usize, needed: usize },
    #[error(
        "unsupported CDR encapsulation {:02x} {:02x} ({}); only plain CDR (XCDR1, 00 00 / 00 01) is read",
        found[0],
        found[1],
        encapsulation_name(*found)
    )]
    Encapsulation { found: [u8; 2] },
    #[error("invalid bool {value:#04x} at offset {offset} (only 0 and 1 are booleans)")]
    InvalidBool { offset: usize, value: u8 },
    #[error("invalid string at offset {offset}: no terminating NUL or not UTF-8")]
    InvalidString { offset: usize },
    #[error(
        "sequence at offset {offset} claims {count} element(s) but only {remaining} byte(s) are left"
    )]
    SequenceTooLong {
        offset: usize,
        count: u64,
        remaining: usize,
    },
    #[error("{count} byte(s) left after the message (at most {MAX_TRAILING_PADDING} of padding)")]
    TrailingBytes { count: usize },
}

/// The name of an encapsulation kind (DDS-XTypes 1.3, 7.6.3.1.2), for error messages: a
/// payload in one of the XCDR2 or parameter-list kinds is a real DDS payload hdsac does not
/// read, and saying which one tells the user what the sender is configured for.
fn encapsulation_name(kind: [u8; 2]) -> &'static str {
    match kind {
        [0x00, 0x00] => "CDR_BE",
        [0x00, 0x01] => "CDR_LE",
        [0x00, 0x02] => "PL_CDR_BE",
        [0x00, 0x03] => "PL_CDR_LE",
        [0x00, 0x06] => "CDR2_BE (XCDR2)",
        [0x00, 0x07] => "CDR2_LE (XCDR2)",
        [0x00, 0x08] => "D_CDR2_BE (XCDR2 delimited)",
        [0x00, 0x09] => "D_CDR2_LE (XCDR2 delimited)",
        [0x00, 0x0a] => "PL_CDR2_BE (XCDR2 parameter list)",
        [0x00, 0x0b] => "PL_CDR2_LE (XCDR2 parameter list)",
        _ => "unknown kind",
    }
}

/// Builds one CDR payload, header first.
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    endian: Endian,
}

impl CdrWriter {
    pub fn new(endian: Endian) -> Self {
        let kind = match endian {
            Endian::Big => 0x00,
            Endian::Little => 0x01,
        };
        Self {
            buf: vec![0x00, kind, 0x00, 0x00],
            endian,
        }
    }

    pub fn endian(&self) -> Endian {
        self.endian
    }

    /// Bytes written so far, header included.
    pub fn len(&self) -> usize {
        self.buf.len()
    }

    /// Always false: the header is written at construction.
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }

    fn align(&mut self, size: usize) {
        let misalign = (self.buf.len() - HEADER_LEN) % size;
        if misalign != 0 {
            self.buf.resize(self.buf.len() + size - misalign, 0);
        }
    }

    fn put<const N: usize>(&mut self, le: [u8; N], be: [u8; N]) {
        self.align(N);
        match self.endian {
            Endian::Little => self.buf.extend_from_slice(&le),
            Endian::Big => self.buf.extend_from_slice(&be),
        }
    }

    pub fn write_u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn write_i8(&mut self, v: i8) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn write_bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    pub fn write_u16(&mut self, v: u16) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    pub fn write_i16(&mut self, v: i16) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    pub fn write_u32(&mut self, v: u32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    pub fn write_i32(&mut self, v: i32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    pub fn write_u64(&mut self, v: u64) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    pub fn write_i64(&mut self, v: i64) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    pub fn write_f32(&mut self, v: f32) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }
    pub fn write_f64(&mut self, v: f64) {
        self.put(v.to_le_bytes(), v.to_be_bytes());
    }

    /// A string: length with the NUL, bytes, NUL. CDR cannot express a string of 4 GiB or more;
    /// its length saturates (such a string cannot be in memory on the vehicles hdsac targets).
    pub fn write_string(&mut self, s: &str) {
        self.write_u32(u32::try_from(s.len() + 1).unwrap_or(u32::MAX));
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// The element count in front of a sequence's elements (saturating like `write_string`).
    pub fn write_sequence_len(&mut self, len: usize) {
        self.write_u32(u32::try_from(len).unwrap_or(u32::MAX));
    }

    /// The payload, header included, with no trailing padding (what rosbags and rosbag2 store).
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads one CDR payload, checking every length against the bytes present.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
    endian: Endian,
}

impl<'a> CdrReader<'a> {
    /// Reads the encapsulation header. Option bytes are not checked: XCDR1 leaves them
    /// reserved and some writers put their trailing padding length there.
    pub fn new(data: &'a [u8]) -> Result<Self, CdrError> {
        let Some(header) = data.get(..HEADER_LEN) else {
            return Err(CdrError::Truncated {
                offset: 0,
                needed: HEADER_LEN - data.len(),
            });
        };
        let endian = match [header[0], header[1]] {
            [0x00, 0x00] => Endian::Big,
            [0x00, 0x01] => Endian::Little,
            found => return Err(CdrError::Encapsulation { found }),
        };
        Ok(Self {
            data,
            pos: HEADER_LEN,
            endian,
        })
    }

    pub fn endian(&self) -> Endian {
        self.endian
    }

    /// Offset of the next byte to read, from the start of the payload (header included).
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        let rest = self.remaining();
        if n > rest {
            return Err(CdrError::Truncated {
                offset: self.pos,
                needed: n - rest,
            });
        }
        let bytes = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn get<const N: usize>(&mut self) -> Result<[u8; N], CdrError> {
        // Check padding and value together so a truncation reports the whole shortfall.
        let pad = (N - (self.pos - HEADER_LEN) % N) % N;
        let rest = self.remaining();
        if pad + N > rest {
            return Err(CdrError::Truncated {
                offset: self.pos,
                needed: pad + N - rest,
            });
        }
        self.pos += pad;
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N)?);
        Ok(out)
    }

    pub fn read_u8(&mut self) -> Result<u8, CdrError> {
        Ok(self.take(1)?[0])
    }
    pub fn read_i8(&mut self) -> Result<i8, CdrError> {
        Ok(i8::from_le_bytes([self.read_u8()?]))
    }
    pub fn read_bool(&mut self) -> Result<bool, CdrError> {
        let offset = self.pos;
        match self.read_u8()? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::InvalidBool { offset, value }),
        }
    }
}

macro_rules! read_numbers {
    ($($name:ident: $ty:ty),* $(,)?) => {
        impl CdrReader<'_> {
            $(
                pub fn $name(&mut self) -> Result<$ty, CdrError> {
                    let bytes = self.get()?;
                    Ok(match self.endian {
                        Endian::Little => <$ty>::from_le_bytes(bytes),
                        Endian::Big => <$ty>::from_be_bytes(bytes),
                    })
                }
            )*
        }
    };
}

read_numbers!(
    read_u16: u16,
    read_i16: i16,
    read_u32: u32,
    read_i32: i32,
    read_u64: u64,
    read_i64: i64,
    read_f32: f32,
    read_f64: f64,
);

impl CdrReader<'_> {
    /// A string. A length of 0 reads as the empty string: Fast-CDR accepts it, although
    /// conforming writers send length 1 and a NUL.
    pub fn read_string(&mut self) -> Result<String, CdrError> {
        let len = self.read_u32()? as usize;
        let offset = self.pos;
        if len == 0 {
            return Ok(String::new());
        }
        let bytes = self.take(len)?;
        let Some((&0, text)) = bytes.split_last() else {
            return Err(CdrError::InvalidString { offset });
        };
        std::str::from_utf8(text)
            .map(str::to_owned)
            .map_err(|_| CdrError::InvalidString { offset })
    }

    /// A sequence's element count, refused when its elements, at `min_element_size` bytes each
    /// at least, could not fit in the bytes left: a decoder must not allocate for a count an
    /// attacker or a corrupt file chose.
    pub fn read_sequence_len(&mut self, min_element_size: usize) -> Result<usize, CdrError> {
        let offset = self.pos;
        let count = self.read_u32()?;
        let remaining = self.remaining();
        let needed = (count as usize).saturating_mul(min_element_size.max(1));
        if needed > remaining {
            return Err(CdrError::SequenceTooLong {
                offset,
                count: u64::from(count),
                remaining,
            });
        }
        Ok(count as usize)
    }

    /// Ends a whole-message decode: at most [`MAX_TRAILING_PADDING`] bytes may be left.
    pub fn finish(self) -> Result<(), CdrError> {
        match self.remaining() {
            n if n <= MAX_TRAILING_PADDING => Ok(()),
            count => Err(CdrError::TrailingBytes { count }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_names_the_byte_order() {
        assert_eq!(CdrWriter::new(Endian::Little).finish(), [0, 1, 0, 0]);
        assert_eq!(CdrWriter::new(Endian::Big).finish(), [0, 0, 0, 0]);
        assert_eq!(
            CdrReader::new(&[0, 1, 0, 0]).map(|r| r.endian()),
            Ok(Endian::Little)
        );
        assert_eq!(
            CdrReader::new(&[0, 0, 0, 0]).map(|r| r.endian()),
            Ok(Endian::Big)
        );
    }

    #[test]
    fn alignment_counts_from_after_the_header() {
        let mut w = CdrWriter::new(Endian::Little);
        w.write_u8(7);
        w.write_f64(1.0);
        w.write_u16(0x0102);
        w.write_u32(3);
        let bytes = w.finish();
        // u8 at 4, f64 aligned to 8 after the header -> at 12, u16 at 20, u32 at 24.
        assert_eq!(bytes.len(), 28);
        assert_eq!(bytes[4], 7);
        assert_eq!(&bytes[12..20], &1.0f64.to_le_bytes());
        assert_eq!(&bytes[20..22], &[0x02, 0x01]);
        assert_eq!(&bytes[24..28], &[3, 0, 0, 0]);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.read_u8(), Ok(7));
        assert_eq!(r.read_f64(), Ok(1.0));
        assert_eq!(r.read_u16(), Ok(0x0102));
        assert_eq!(r.read_u32(), Ok(3));
        assert_eq!(r.remaining(), 0);
        assert_eq!(r.position(), 28);
    }

    #[test]
    fn big_endian_numbers_and_strings() {
        let mut w = CdrWriter::new(Endian::Big);
        w.write_i32(-2);
        w.write_string("map");
        w.write_i16(-3);
        w.write_u64(0x0102_0304_0506_0708);
        w.write_f32(-0.5);
        w.write_i64(-1);
        w.write_i8(-4);
        w.write_bool(true);
        let bytes = w.finish();
        assert_eq!(&bytes[4..8], &[0xff, 0xff, 0xff, 0xfe]);
        assert_eq!(&bytes[8..16], &[0, 0, 0, 4, b'm', b'a', b'p', 0]);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.read_i32(), Ok(-2));
        assert_eq!(r.read_string().as_deref(), Ok("map"));
        assert_eq!(r.read_i16(), Ok(-3));
        assert_eq!(r.read_u64(), Ok(0x0102_0304_0506_0708));
        assert_eq!(r.read_f32(), Ok(-0.5));
        assert_eq!(r.read_i64(), Ok(-1));
        assert_eq!(r.read_i8(), Ok(-4));
        assert_eq!(r.read_bool(), Ok(true));
        assert_eq!(r.finish(), Ok(()));
    }

    #[test]
    fn other_encapsulations_are_refused_by_name() {
        for (kind, name) in [
            ([0x00, 0x03], "PL_CDR_LE"),
            ([0x00, 0x07], "CDR2_LE"),
            ([0x00, 0x0b], "PL_CDR2_LE"),
            ([0x12, 0x34], "unknown"),
        ] {
            let err = CdrReader::new(&[kind[0], kind[1], 0, 0]).unwrap_err();
            assert_eq!(err, CdrError::Encapsulation { found: kind });
            assert!(err.to_string().contains(name), "{err}");
        }
    }

    #[test]
    fn short_header_is_truncated() {
        assert_eq!(
            CdrReader::new(&[0, 1]).unwrap_err(),
            CdrError::Truncated {
                offset: 0,
                needed: 2
            }
        );
    }

    #[test]
    fn bool_other_than_0_or_1_is_refused() {
        let mut r = CdrReader::new(&[0, 1, 0, 0, 2]).unwrap();
        assert_eq!(
            r.read_bool(),
            Err(CdrError::InvalidBool {
                offset: 4,
                value: 2
            })
        );
    }

    #[test]
    fn strings_need_a_nul_and_utf8() {
        // Length 3 but the last byte is not a NUL.
        let mut r = CdrReader::new(&[0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', b'c']).unwrap();
        assert_eq!(r.read_string(), Err(CdrError::InvalidString { offset: 8 }));
        let mut r = CdrReader::new(&[0, 1, 0, 0, 3, 0, 0, 0, 0xff, 0xfe, 0]).unwrap();
        assert_eq!(r.read_string(), Err(CdrError::InvalidString { offset: 8 }));
        // A length past the end is a truncation, not a bad string.
        let mut r = CdrReader::new(&[0, 1, 0, 0, 9, 0, 0, 0, b'a', 0]).unwrap();
        assert_eq!(
            r.read_string(),
            Err(CdrError::Truncated {
                offset: 8,
                needed: 7
            })
        );
        // Length 0 (no NUL at all) reads as empty, as Fast-CDR does.
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(r.read_string().as_deref(), Ok(""));
    }

    #[test]
    fn a_sequence_count_beyond_the_bytes_left_is_refused_before_allocating() {
        let mut r = CdrReader::new(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 1, 2, 3]).unwrap();
        assert_eq!(
            r.read_sequence_len(1),
            Err(CdrError::SequenceTooLong {
                offset: 4,
                count: u64::from(u32::MAX),
                remaining: 3
            })
        );
        // Two 8-byte elements need 16 bytes; 12 are there.
        let mut bytes = vec![0, 1, 0, 0, 2, 0, 0, 0];
        bytes.extend([0; 12]);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert!(matches!(
            r.read_sequence_len(8),
            Err(CdrError::SequenceTooLong { count: 2, .. })
        ));
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.read_sequence_len(6), Ok(2));
    }

    #[test]
    fn trailing_padding_up_to_three_bytes() {
        for extra in 0..=3 {
            let mut bytes = vec![0, 1, 0, 0, 1];
            bytes.extend(std::iter::repeat_n(0, extra));
            let mut r = CdrReader::new(&bytes).unwrap();
            assert_eq!(r.read_bool(), Ok(true));
            assert_eq!(r.finish(), Ok(()));
        }
        let mut r = CdrReader::new(&[0, 1, 0, 0, 1, 0, 0, 0, 0]).unwrap();
        assert_eq!(r.read_bool(), Ok(true));
        assert_eq!(r.finish(), Err(CdrError::TrailingBytes { count: 4 }));
    }

    #[test]
    fn padding_past_the_end_is_truncation() {
        let mut r = CdrReader::new(&[0, 1, 0, 0, 1, 0]).unwrap();
        assert_eq!(r.read_u8(), Ok(1));
        assert_eq!(
            r.read_u32(),
            Err(CdrError::Truncated {
                offset: 5,
                needed: 6
            })
        );
    }
}
