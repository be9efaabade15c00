//! A fixed-capacity UTF-8 string that can live in shared memory (no heap pointer).

use core::fmt;
use iceoryx2::prelude::*;

/// Up to `N` bytes of UTF-8, zero padded. Longer input is cut at a character boundary.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct FixedStr<const N: usize> {
    len: u32,
    bytes: [u8; N],
}

impl<const N: usize> Default for FixedStr<N> {
    fn default() -> Self {
        Self {
            len: 0,
            bytes: [0; N],
        }
    }
}

impl<const N: usize> FixedStr<N> {
    /// Copies `s`, truncated to the capacity at a character boundary.
    pub fn new(s: &str) -> Self {
        let mut end = s.len().min(N);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        let mut out = Self::default();
        out.bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
        out.len = end as u32;
        out
    }

    /// The stored text.
    pub fn as_str(&self) -> &str {
        let len = (self.len as usize).min(N);
        // Only `new` writes the bytes, always at a char boundary; fall back to "" if shared
        // memory was scribbled on by a foreign writer.
        core::str::from_utf8(&self.bytes[..len]).unwrap_or("")
    }

    /// Whether the string is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl<const N: usize> fmt::Debug for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl<const N: usize> fmt::Display for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncates_at_char_boundary() {
        let s = FixedStr::<4>::new("aéé");
        assert_eq!(s.as_str(), "aé");
        assert_eq!(FixedStr::<8>::new("camera").as_str(), "camera");
    }
}
