//! OMG CDR (XCDR1), the encoding ROS 2 gives its messages: a 4-byte
//! encapsulation header (representation id and options), then each value
//! aligned to its own size (8 for float64), counted from after the header.
//! Strings are a u32 length that counts a closing NUL, then the bytes and the
//! NUL; sequences are a u32 count, then the elements; fixed arrays have no count.

/// The encapsulation ids of plain CDR, big and little endian.
const CDR_BE: [u8; 2] = [0x00, 0x00];
const CDR_LE: [u8; 2] = [0x00, 0x01];

/// Reads one message. Every error says what was read, what was declared and
/// what was left, so that a message shorter than its declared size is named.
pub struct CdrReader<'a> {
    body: &'a [u8],
    pos: usize,
    little: bool,
}

pub type CdrResult<T> = std::result::Result<T, String>;

impl<'a> CdrReader<'a> {
    pub fn new(message: &'a [u8]) -> CdrResult<Self> {
        let (header, body) = message.split_at_checked(4).ok_or_else(|| {
            format!(
                "{} bytes: shorter than the 4-byte CDR header",
                message.len()
            )
        })?;
        let little = match [header[0], header[1]] {
            CDR_LE => true,
            CDR_BE => false,
            id => return Err(format!("encapsulation {id:02x?} is not plain CDR")),
        };
        Ok(CdrReader {
            body,
            pos: 0,
            little,
        })
    }

    fn align(&mut self, size: usize) {
        self.pos = self.pos.next_multiple_of(size).min(self.body.len());
    }

    fn take(&mut self, n: usize, what: &str) -> CdrResult<&'a [u8]> {
        let left = self.body.len() - self.pos;
        if n > left {
            return Err(format!(
                "the message is shorter than declared: {what} needs {n} bytes at offset {}, {left} are left",
                self.pos + 4
            ));
        }
        let bytes = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn fixed<const N: usize>(&mut self, what: &str) -> CdrResult<[u8; N]> {
        self.align(N);
        let mut bytes: [u8; N] = self.take(N, what)?.try_into().expect("N bytes taken");
        if !self.little {
            bytes.reverse();
        }
        Ok(bytes)
    }

    pub fn u8(&mut self, what: &str) -> CdrResult<u8> {
        Ok(self.take(1, what)?[0])
    }

    pub fn bool(&mut self, what: &str) -> CdrResult<bool> {
        Ok(self.u8(what)? != 0)
    }

    pub fn u32(&mut self, what: &str) -> CdrResult<u32> {
        self.fixed(what).map(u32::from_le_bytes)
    }

    pub fn i32(&mut self, what: &str) -> CdrResult<i32> {
        self.fixed(what).map(i32::from_le_bytes)
    }

    pub fn f64(&mut self, what: &str) -> CdrResult<f64> {
        self.fixed(what).map(f64::from_le_bytes)
    }

    /// A sequence's count, checked against the bytes left before anything
    /// is allocated for it.
    fn count(&mut self, element: usize, what: &str) -> CdrResult<usize> {
        let n = self.u32(what)? as usize;
        let left = self.body.len() - self.pos;
        if n.saturating_mul(element) > left {
            return Err(format!(
                "the message is shorter than declared: {what} declares {n} elements of {element} bytes, {left} bytes are left"
            ));
        }
        Ok(n)
    }

    pub fn string(&mut self, what: &str) -> CdrResult<String> {
        let n = self.count(1, what)?;
        let bytes = self.take(n, what)?;
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        String::from_utf8(text.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }

    /// A `uint8[]`, borrowed from the message.
    pub fn bytes(&mut self, what: &str) -> CdrResult<&'a [u8]> {
        let n = self.count(1, what)?;
        self.take(n, what)
    }

    pub fn f64_seq(&mut self, what: &str) -> CdrResult<Vec<f64>> {
        let n = self.count(8, what)?;
        (0..n).map(|_| self.f64(what)).collect()
    }

    pub fn f64_array<const N: usize>(&mut self, what: &str) -> CdrResult<[f64; N]> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(what)?;
        }
        Ok(out)
    }
}

/// Writes one message, little endian, as ROS 2 does.
pub struct CdrWriter {
    out: Vec<u8>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        let mut out = Vec::with_capacity(256);
        out.extend_from_slice(&[CDR_LE[0], CDR_LE[1], 0, 0]);
        CdrWriter { out }
    }
}

impl CdrWriter {
    fn align(&mut self, size: usize) {
        let body = self.out.len() - 4;
        self.out.resize(4 + body.next_multiple_of(size), 0);
    }

    pub fn u8(&mut self, v: u8) {
        self.out.push(v);
    }

    pub fn bool(&mut self, v: bool) {
        self.u8(u8::from(v));
    }

    /// A value of N bytes, aligned to N.
    fn put<const N: usize>(&mut self, bytes: [u8; N]) {
        self.align(N);
        self.out.extend_from_slice(&bytes);
    }

    pub fn u32(&mut self, v: u32) {
        self.put(v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.put(v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.put(v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.put(v.to_le_bytes());
    }

    /// A length or count; a message over 4 GiB cannot be written in CDR.
    fn len(&mut self, n: usize) {
        self.u32(u32::try_from(n).expect("a CDR sequence under 4 Gi elements"));
    }

    pub fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }

    pub fn bytes(&mut self, data: &[u8]) {
        self.len(data.len());
        self.out.extend_from_slice(data);
    }

    /// The count of a sequence whose elements the caller writes next.
    pub fn count(&mut self, n: usize) {
        self.len(n);
    }

    pub fn f64s(&mut self, values: &[f64]) {
        for &v in values {
            self.f64(v);
        }
    }

    pub fn finish(self) -> Vec<u8> {
        self.out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bytes of a `std_msgs/Header` (sec 1, nanosec 2, frame "ab") and a
    /// float64 after it, laid out by hand from the CDR rules.
    #[test]
    fn alignment_and_strings_by_hand() {
        let mut w = CdrWriter::default();
        w.i32(1);
        w.u32(2);
        w.string("ab");
        w.f64(0.5);
        let bytes = w.finish();
        let mut expected = vec![
            0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, b'a', b'b', 0,
        ];
        expected.push(0); // 15 body bytes, padded to 16 for the float64
        expected.extend(0.5f64.to_le_bytes());
        assert_eq!(bytes, expected);
        let mut r = CdrReader::new(&bytes).unwrap();
        assert_eq!(r.i32("sec"), Ok(1));
        assert_eq!(r.u32("nanosec"), Ok(2));
        assert_eq!(r.string("frame_id").as_deref(), Ok("ab"));
        assert_eq!(r.f64("x"), Ok(0.5));
    }

    #[test]
    fn big_endian_is_read() {
        let bytes = [0, 0, 0, 0, 0, 0, 0, 7];
        assert_eq!(CdrReader::new(&bytes).unwrap().u32("n"), Ok(7));
    }

    #[test]
    fn a_short_message_names_what_it_declared() {
        // A uint8[] that declares 100 bytes and holds 2.
        let bytes = [0, 1, 0, 0, 100, 0, 0, 0, 1, 2];
        let e = CdrReader::new(&bytes).unwrap().bytes("data").unwrap_err();
        assert!(
            e.contains("shorter than declared") && e.contains("100"),
            "{e}"
        );
        let e = CdrReader::new(&bytes[..2]).err().unwrap();
        assert!(e.contains("4-byte CDR header"), "{e}");
        let e = CdrReader::new(&[0, 9, 0, 0]).err().unwrap();
        assert!(e.contains("not plain CDR"), "{e}");
    }
}
