//! The policy-bank blob: what travels from the training machine to a device.
//!
//! Layout (all integers little-endian):
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `CSPB` |
//! | 4..6 | format version ([`FORMAT_VERSION`]) |
//! | 6..8 | reserved, must be 0 |
//! | 8..12 | payload length in bytes |
//! | 12..16 | CRC-32 (IEEE) of the payload |
//! | 16.. | payload: postcard records |
//!
//! The payload is a [`BlobHeader`] (architecture, observation and action sizes, record counts)
//! followed by the records of the bank's pools in order: policies, programs, nodes, units, terms.
//! Records are decoded one at a time straight into the bank's fixed pools, so decoding needs no
//! allocator and no large stack value. Every index, count, operator and coefficient is validated;
//! anything else is a [`BlobError`], never a panic or an out-of-bounds read.

use crate::arch::{Arch, ArchKind, MAX_SLOTS};
use crate::bank::{
    CONST_SRC, Context, MAX_ACTIONS, MAX_CONTEXT_VALUES, Node, PolicyBank, PolicyEntry, Program,
    Term, Unit,
};
use crate::error::CapacityError;
use serde::{Deserialize, Serialize};

/// The four magic bytes that open every blob.
pub const MAGIC: [u8; 4] = *b"CSPB";
/// The blob format version this crate writes and reads.
pub const FORMAT_VERSION: u16 = 1;
/// Size of the fixed frame before the payload.
pub const FRAME_LEN: usize = 16;

/// Why a blob could not be encoded or decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum BlobError {
    /// Shorter than the frame, or than the payload length it declares.
    Truncated,
    /// Longer than the frame and payload it declares.
    TrailingBytes,
    /// The first four bytes are not `CSPB`: not a policy bank.
    BadMagic,
    /// A format version this build does not read.
    UnsupportedVersion {
        /// The version found.
        found: u16,
    },
    /// The payload does not match its CRC-32.
    Checksum,
    /// A record could not be decoded (bad varint, unknown operator, wrong type).
    Malformed,
    /// The frame's reserved bytes are not zero, or the architecture or sizes are not valid.
    InvalidHeader,
    /// A record points outside its pool or at a later value.
    IndexOutOfRange,
    /// A coefficient or box bound is NaN or infinite, or a box is empty.
    NonFinite,
    /// The bank's capacity is too small for the blob.
    Capacity(CapacityError),
    /// Two policies share a context id (ids select policies, so they must be unique).
    DuplicateContext,
    /// The output buffer is too small to encode into.
    BufferTooSmall,
}

impl core::fmt::Display for BlobError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            BlobError::Truncated => write!(f, "blob is truncated"),
            BlobError::TrailingBytes => write!(f, "blob has bytes after its payload"),
            BlobError::BadMagic => write!(f, "not a CSP policy bank (bad magic bytes)"),
            BlobError::UnsupportedVersion { found } => write!(
                f,
                "unsupported bank format version {found} (this build reads {FORMAT_VERSION})"
            ),
            BlobError::Checksum => write!(f, "bank checksum mismatch (corrupt blob)"),
            BlobError::Malformed => write!(f, "malformed bank record"),
            BlobError::InvalidHeader => write!(f, "invalid bank header"),
            BlobError::IndexOutOfRange => write!(f, "bank record index out of range"),
            BlobError::NonFinite => write!(f, "bank holds a non-finite coefficient"),
            BlobError::Capacity(e) => write!(f, "{e}"),
            BlobError::DuplicateContext => write!(f, "two policies share a context id"),
            BlobError::BufferTooSmall => write!(f, "output buffer too small"),
        }
    }
}

impl core::error::Error for BlobError {}

impl From<postcard::Error> for BlobError {
    fn from(e: postcard::Error) -> Self {
        match e {
            postcard::Error::SerializeBufferFull => BlobError::BufferTooSmall,
            postcard::Error::DeserializeUnexpectedEnd => BlobError::Truncated,
            _ => BlobError::Malformed,
        }
    }
}

/// The first payload record: what every policy of the bank shares, and the record counts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BlobHeader {
    /// Architecture kind.
    pub arch: ArchKind,
    /// Observation size.
    pub n_obs: u8,
    /// Action dimensions per policy.
    pub n_actions: u8,
    /// Number of policies.
    pub policies: u32,
    /// Number of programs (policies x action dimensions).
    pub programs: u32,
    /// Number of operator nodes.
    pub nodes: u32,
    /// Number of linear units.
    pub units: u32,
    /// Number of terms.
    pub terms: u32,
}

/// CRC-32 (IEEE 802.3, reflected, as zlib computes it).
pub fn crc32(bytes: &[u8]) -> u32 {
    const TABLE: [u32; 256] = {
        let mut t = [0u32; 256];
        let mut i = 0;
        while i < 256 {
            let mut c = i as u32;
            let mut k = 0;
            while k < 8 {
                c = if c & 1 != 0 {
                    0xEDB8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
                k += 1;
            }
            t[i] = c;
            i += 1;
        }
        t
    };
    let mut c = !0u32;
    for &b in bytes {
        c = TABLE[((c ^ b as u32) & 0xFF) as usize] ^ (c >> 8);
    }
    !c
}

struct Writer<'b> {
    buf: &'b mut [u8],
    pos: usize,
}

impl Writer<'_> {
    fn put<T: Serialize>(&mut self, v: &T) -> Result<(), BlobError> {
        let rest = self
            .buf
            .get_mut(self.pos..)
            .ok_or(BlobError::BufferTooSmall)?;
        let used = postcard::to_slice(v, rest)?.len();
        self.pos += used;
        Ok(())
    }
}

impl<const P: usize, const N: usize> PolicyBank<P, N> {
    /// An upper bound of the encoded size, to size the output buffer.
    pub fn encoded_len_bound(&self) -> usize {
        FRAME_LEN
            + 32
            + self.policies.len() * (5 + 1 + 4 * MAX_CONTEXT_VALUES + 5)
            + self.programs.len() * (5 + 3 + 5 + 8)
            + self.nodes.len() * (1 + 5)
            + self.units.len() * (4 + 5 + 3 + 4)
            + self.terms.len() * (3 + 4)
    }

    /// Encodes the bank into `buf`, returning the number of bytes written.
    pub fn encode(&self, buf: &mut [u8]) -> Result<usize, BlobError> {
        if buf.len() < FRAME_LEN {
            return Err(BlobError::BufferTooSmall);
        }
        let header = BlobHeader {
            arch: self.header.arch.kind(),
            n_obs: self.header.arch.n_inputs() as u8,
            n_actions: self.header.n_actions,
            policies: self.policies.len() as u32,
            programs: self.programs.len() as u32,
            nodes: self.nodes.len() as u32,
            units: self.units.len() as u32,
            terms: self.terms.len() as u32,
        };
        let (frame, payload) = buf.split_at_mut(FRAME_LEN);
        let mut w = Writer {
            buf: payload,
            pos: 0,
        };
        w.put(&header)?;
        for p in &self.policies {
            w.put(p)?;
        }
        for p in &self.programs {
            w.put(p)?;
        }
        for p in &self.nodes {
            w.put(p)?;
        }
        for p in &self.units {
            w.put(p)?;
        }
        for p in &self.terms {
            w.put(p)?;
        }
        let len = w.pos;
        let crc = crc32(&payload[..len]);
        frame[0..4].copy_from_slice(&MAGIC);
        frame[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
        frame[6..8].copy_from_slice(&[0, 0]);
        frame[8..12].copy_from_slice(&(len as u32).to_le_bytes());
        frame[12..16].copy_from_slice(&crc.to_le_bytes());
        Ok(FRAME_LEN + len)
    }

    /// Decodes a blob into a new bank.
    ///
    /// The bank is returned by value; on a microcontroller prefer a static or long-lived
    /// [`PolicyBank::empty`] and [`PolicyBank::decode_into`], which never move it.
    pub fn decode(bytes: &[u8]) -> Result<Self, BlobError> {
        let mut bank = Self::empty();
        bank.decode_into(bytes)?;
        Ok(bank)
    }

    /// Decodes a blob into this bank, replacing what it held. On error the bank is left empty
    /// (keep a second bank to go on serving the last good one).
    pub fn decode_into(&mut self, bytes: &[u8]) -> Result<(), BlobError> {
        self.clear();
        let result = self.decode_inner(bytes);
        if result.is_err() {
            self.clear();
        }
        result
    }

    fn decode_inner(&mut self, bytes: &[u8]) -> Result<(), BlobError> {
        let payload = check_frame(bytes)?;
        let (h, mut rest) = postcard::take_from_bytes::<BlobHeader>(payload)?;
        let arch = Arch::new(h.arch, h.n_obs as usize).map_err(|_| BlobError::InvalidHeader)?;
        if h.n_actions == 0 || h.n_actions as usize > MAX_ACTIONS {
            return Err(BlobError::InvalidHeader);
        }
        if h.programs != h.policies * h.n_actions as u32 {
            return Err(BlobError::InvalidHeader);
        }
        let cap = |count: u32, cap: usize, e: CapacityError| {
            if count as usize > cap {
                Err(BlobError::Capacity(e))
            } else {
                Ok(())
            }
        };
        cap(h.policies, P, CapacityError::Policies)?;
        for c in [h.programs, h.nodes, h.units, h.terms] {
            cap(c, N, CapacityError::Pool)?;
        }
        self.header.arch = arch;
        self.header.n_actions = h.n_actions;
        fn take<'a, T: Deserialize<'a>>(rest: &mut &'a [u8]) -> Result<T, BlobError> {
            let (v, r) = postcard::take_from_bytes::<T>(rest)?;
            *rest = r;
            Ok(v)
        }
        // Pushes cannot fail: the counts were checked against the capacities above.
        for _ in 0..h.policies {
            let p: PolicyEntry = take(&mut rest)?;
            if p.context.values.iter().any(|v| !v.is_finite()) {
                return Err(BlobError::NonFinite);
            }
            self.policies
                .push(p)
                .map_err(|_| BlobError::Capacity(CapacityError::Policies))?;
        }
        for _ in 0..h.programs {
            let p: Program = take(&mut rest)?;
            self.programs
                .push(p)
                .map_err(|_| BlobError::Capacity(CapacityError::Pool))?;
        }
        for _ in 0..h.nodes {
            let p: Node = take(&mut rest)?;
            self.nodes
                .push(p)
                .map_err(|_| BlobError::Capacity(CapacityError::Pool))?;
        }
        for _ in 0..h.units {
            let p: Unit = take(&mut rest)?;
            self.units
                .push(p)
                .map_err(|_| BlobError::Capacity(CapacityError::Pool))?;
        }
        for _ in 0..h.terms {
            let p: Term = take(&mut rest)?;
            self.terms
                .push(p)
                .map_err(|_| BlobError::Capacity(CapacityError::Pool))?;
        }
        if !rest.is_empty() {
            return Err(BlobError::TrailingBytes);
        }
        self.validate()?;
        self.build_forms();
        Ok(())
    }

    /// Checks that every record is consistent: indices in range, each term reading only the
    /// observation or an earlier node of its own program, finite coefficients.
    fn validate(&self) -> Result<(), BlobError> {
        let n_act = self.n_actions();
        let n_obs = self.n_obs();
        for (i, p) in self.policies.iter().enumerate() {
            if self.policies[..i]
                .iter()
                .any(|q| q.context.id == p.context.id)
            {
                return Err(BlobError::DuplicateContext);
            }
            let end = (p.first_program as usize).checked_add(n_act);
            if end.is_none_or(|e| e > self.programs.len()) {
                return Err(BlobError::IndexOutOfRange);
            }
        }
        for prog in &self.programs {
            let m = prog.map;
            if !(m.low.is_finite() && m.high.is_finite() && m.low < m.high) {
                return Err(BlobError::NonFinite);
            }
            let n_nodes = prog.n_nodes as usize;
            if n_obs + n_nodes > MAX_SLOTS {
                return Err(BlobError::IndexOutOfRange);
            }
            let first = prog.first_node as usize;
            let nodes = self
                .nodes
                .get(first..first.saturating_add(n_nodes))
                .filter(|s| s.len() == n_nodes)
                .ok_or(BlobError::IndexOutOfRange)?;
            for (i, node) in nodes.iter().enumerate() {
                for a in 0..node.op.arity() {
                    let u = self
                        .units
                        .get((node.first_unit as usize).saturating_add(a))
                        .ok_or(BlobError::IndexOutOfRange)?;
                    self.validate_unit(u, n_obs + i)?;
                }
            }
            let out = self
                .units
                .get(prog.output_unit as usize)
                .ok_or(BlobError::IndexOutOfRange)?;
            self.validate_unit(out, n_obs + n_nodes)?;
        }
        Ok(())
    }

    fn validate_unit(&self, u: &Unit, readable: usize) -> Result<(), BlobError> {
        if !(u.init.is_finite() && u.bias.is_finite()) {
            return Err(BlobError::NonFinite);
        }
        let s = u.first_term as usize;
        let terms = self
            .terms
            .get(s..s.saturating_add(u.n_terms as usize))
            .filter(|t| t.len() == u.n_terms as usize)
            .ok_or(BlobError::IndexOutOfRange)?;
        for t in terms {
            if !t.coef.is_finite() {
                return Err(BlobError::NonFinite);
            }
            if t.src != CONST_SRC && t.src as usize >= readable {
                return Err(BlobError::IndexOutOfRange);
            }
        }
        Ok(())
    }
}

/// Two banks: one serving, one to decode an update into. A corrupt, truncated, oversized or
/// incompatible update is rejected with its error and the last good bank goes on serving; a good
/// update takes over at once. Costs twice a bank's memory; decoding in place into a single bank
/// ([`PolicyBank::decode_into`]) leaves it empty when the blob is bad.
pub struct ServingBank<const P: usize, const N: usize> {
    banks: [PolicyBank<P, N>; 2],
    active: usize,
}

impl<const P: usize, const N: usize> ServingBank<P, N> {
    /// Two empty banks: nothing serves until the first good [`ServingBank::update`].
    pub const fn new() -> Self {
        Self {
            banks: [PolicyBank::empty(), PolicyBank::empty()],
            active: 0,
        }
    }

    /// Decodes `blob` into the spare bank and, when it is good, makes it the serving one. On
    /// error the serving bank is unchanged.
    pub fn update(&mut self, blob: &[u8]) -> Result<(), BlobError> {
        let spare = 1 - self.active;
        self.banks[spare].decode_into(blob)?;
        self.active = spare;
        Ok(())
    }

    /// Builds the next bank in the spare slot: `build` gets the serving bank and the spare one
    /// and, when it succeeds, the spare becomes the serving bank in one step (an index change).
    /// On error the serving bank is unchanged (on-device adaptation builds its banks this way).
    pub fn update_with<E>(
        &mut self,
        build: impl FnOnce(&PolicyBank<P, N>, &mut PolicyBank<P, N>) -> Result<(), E>,
    ) -> Result<(), E> {
        let [a, b] = &mut self.banks;
        let (serving, spare) = if self.active == 0 { (&*a, b) } else { (&*b, a) };
        build(serving, spare)?;
        self.active = 1 - self.active;
        Ok(())
    }

    /// The serving bank (empty before the first good update).
    pub fn bank(&self) -> &PolicyBank<P, N> {
        &self.banks[self.active]
    }
}

impl<const P: usize, const N: usize> Default for ServingBank<P, N> {
    fn default() -> Self {
        Self::new()
    }
}

/// Checks the frame (length, magic, version, checksum) and returns the payload.
pub fn check_frame(bytes: &[u8]) -> Result<&[u8], BlobError> {
    if bytes.len() < FRAME_LEN {
        return Err(if bytes.len() >= 4 && bytes[..4] != MAGIC {
            BlobError::BadMagic
        } else {
            BlobError::Truncated
        });
    }
    if bytes[..4] != MAGIC {
        return Err(BlobError::BadMagic);
    }
    let version = u16::from_le_bytes([bytes[4], bytes[5]]);
    if version != FORMAT_VERSION {
        return Err(BlobError::UnsupportedVersion { found: version });
    }
    // Reserved bytes must be zero, so that a future version can give them a meaning that this
    // one would otherwise silently ignore (and so that every single-bit error is caught).
    if bytes[6..8] != [0, 0] {
        return Err(BlobError::InvalidHeader);
    }
    let len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
    let crc = u32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]);
    let payload = &bytes[FRAME_LEN..];
    if payload.len() < len {
        return Err(BlobError::Truncated);
    }
    if payload.len() > len {
        return Err(BlobError::TrailingBytes);
    }
    if crc32(payload) != crc {
        return Err(BlobError::Checksum);
    }
    Ok(payload)
}

// Keeps `Context` in this module's documented record list.
#[allow(dead_code)]
fn _records(_: &Context) {}
