//! The adapter blob: the trained context encoder, parameter generator and path selector, so that
//! a device can infer its task from its own transitions and build its own policy
//! ([`crate::adapt`]).
//!
//! Layout (all integers and floats little-endian):
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `CSPA` |
//! | 4..6 | format version ([`ADAPTER_VERSION`]) |
//! | 6..8 | reserved, must be 0 |
//! | 8..12 | payload length in bytes |
//! | 12..16 | CRC-32 (IEEE) of the payload |
//! | 16.. | payload |
//!
//! The payload opens with a header:
//!
//! | bytes | field |
//! |---|---|
//! | 0 | architecture kind ([`ArchKind`] index) |
//! | 1 | observation size n |
//! | 2 | action dimensions A |
//! | 3 | latent size L |
//! | 4 | weight format ([`WeightFormat`]: 0 f32, 1 int8) |
//! | 5 | flags: bit 0 set when context rows hold the next observation (`[s, a, r, s']`) |
//! | 6 | encoder hidden layers E |
//! | 7 | generator hidden layers G |
//! | 8.. | E `u16` encoder hidden widths, G `u16` generator hidden widths |
//! | .. | A action maps, each `f32` low and `f32` high |
//!
//! and then the weights, each dense layer as its `[in, out]` weight matrix (row-major) followed by
//! its `out` biases. In f32 every value is an `f32`. In int8 a layer is its `f32` scale `s`, then
//! its weights as `i8` values `q` (the weight is `q as f32 * s`, with `s = max|w| / 127` and `q`
//! the weight over `s` rounded to the nearest integer), then its biases as `f32`. The layers: the encoder `C -> hidden... -> 2L` (C = 2n + A + 1 with the next
//! observation, n + A + 1 without); then per action dimension the three generator networks of
//! that dimension, each `L -> hidden... -> out`: coefficients (out = W), biases (out = B) and
//! selection logits (out = W). Hidden layers use ReLU.
//!
//! Nothing is copied on decode: an [`Adapter`] is a validated view of the bytes, which on a
//! device stay in flash, and the forward passes read the weights from them as they go.

use crate::arch::{Arch, ArchKind, MAX_INPUTS};
use crate::bank::{ActionMap, MAX_ACTIONS};
use crate::blob::crc32;

/// The four magic bytes that open every adapter blob.
pub const ADAPTER_MAGIC: [u8; 4] = *b"CSPA";
/// The adapter format version this crate writes and reads.
pub const ADAPTER_VERSION: u16 = 1;
/// Size of the fixed frame before the payload.
pub const ADAPTER_FRAME_LEN: usize = 16;
/// Largest latent size.
pub const MAX_LATENT: usize = 16;
/// Largest width of a hidden layer of the encoder or the generator.
pub const MAX_HIDDEN: usize = 256;
/// Largest number of hidden layers of the encoder or of each generator network.
pub const MAX_HIDDEN_LAYERS: usize = 4;
/// Largest context row: `[s, a, r, s']` at the largest observation and action sizes.
pub const MAX_CONTEXT: usize = 2 * MAX_INPUTS + MAX_ACTIONS + 1;
/// The weight-format byte of f32 weights.
pub const FORMAT_F32: u8 = 0;

/// How the weights of an adapter are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WeightFormat {
    /// Every weight and bias an `f32` (format byte 0).
    F32,
    /// Weights as `i8` with one `f32` scale per layer, biases as `f32` (format byte 1): about a
    /// quarter of the f32 size.
    Int8,
}

impl WeightFormat {
    /// The format byte.
    pub const fn byte(self) -> u8 {
        match self {
            WeightFormat::F32 => FORMAT_F32,
            WeightFormat::Int8 => 1,
        }
    }

    /// The format of a format byte.
    pub const fn from_byte(b: u8) -> Option<Self> {
        match b {
            0 => Some(WeightFormat::F32),
            1 => Some(WeightFormat::Int8),
            _ => None,
        }
    }

    /// Bytes of one dense layer `fi -> fo`.
    const fn layer_bytes(self, fi: usize, fo: usize) -> usize {
        match self {
            WeightFormat::F32 => 4 * (fi * fo + fo),
            WeightFormat::Int8 => 4 + fi * fo + 4 * fo,
        }
    }
}

const FLAG_NEXT_OBS: u8 = 1;
const FIXED_HEADER: usize = 8;

/// Why an adapter blob could not be encoded or decoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum AdapterError {
    /// Shorter than the frame, or than the payload length it declares.
    Truncated,
    /// Longer than the frame and payload it declares.
    TrailingBytes,
    /// The first four bytes are not `CSPA`: not an adapter.
    BadMagic,
    /// The bytes are a policy bank (`CSPB`), not an adapter.
    PolicyBank,
    /// A format version this build does not read.
    UnsupportedVersion {
        /// The version found.
        found: u16,
    },
    /// The payload does not match its CRC-32.
    Checksum,
    /// The reserved bytes, the architecture, a size, a flag or the weight format is not valid.
    InvalidHeader,
    /// The payload length differs from what the header's sizes need.
    Length,
    /// A weight, bias or action-map bound is NaN or infinite, or a box is empty.
    NonFinite,
    /// The layers given to [`encode`] do not have the sizes the spec names.
    Shape,
    /// The output buffer is too small to encode into.
    BufferTooSmall,
}

impl core::fmt::Display for AdapterError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            AdapterError::Truncated => write!(f, "adapter is truncated"),
            AdapterError::TrailingBytes => write!(f, "adapter has bytes after its payload"),
            AdapterError::BadMagic => write!(f, "not a CSP adapter (bad magic bytes)"),
            AdapterError::PolicyBank => {
                write!(
                    f,
                    "this is a policy bank, not an adapter (`csp export --adapter` writes one)"
                )
            }
            AdapterError::UnsupportedVersion { found } => write!(
                f,
                "unsupported adapter format version {found} (this build reads {ADAPTER_VERSION})"
            ),
            AdapterError::Checksum => write!(f, "adapter checksum mismatch (corrupt file)"),
            AdapterError::InvalidHeader => write!(f, "invalid adapter header"),
            AdapterError::Length => {
                write!(f, "adapter payload length does not match its sizes")
            }
            AdapterError::NonFinite => write!(f, "adapter holds a non-finite value"),
            AdapterError::Shape => write!(f, "adapter layers do not match their sizes"),
            AdapterError::BufferTooSmall => write!(f, "output buffer too small"),
        }
    }
}

impl core::error::Error for AdapterError {}

/// What an adapter is for: architecture, sizes, layer widths and action maps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdapterSpec<'a> {
    /// The symbolic network's architecture (observation size included).
    pub arch: Arch,
    /// Action dimensions.
    pub n_actions: usize,
    /// Latent size.
    pub latent_dim: usize,
    /// Whether context rows hold the next observation.
    pub use_next_obs: bool,
    /// How the weights are stored.
    pub format: WeightFormat,
    /// Hidden widths of the encoder.
    pub encoder_hidden: &'a [usize],
    /// Hidden widths of each generator network.
    pub generator_hidden: &'a [usize],
    /// The action maps, one per action dimension.
    pub maps: &'a [ActionMap],
}

/// One dense layer to encode: `[in, out]` weights (row-major) and `out` biases.
#[derive(Clone, Copy, Debug)]
pub struct LayerParams<'a> {
    /// Weights, `in * out`, input-major.
    pub weights: &'a [f32],
    /// Biases, `out`.
    pub biases: &'a [f32],
}

/// The generator networks of one action dimension, each a list of layers.
#[derive(Clone, Copy, Debug)]
pub struct MemberParams<'a> {
    /// Coefficient generator `L -> hidden... -> W`.
    pub constw: &'a [LayerParams<'a>],
    /// Bias generator `L -> hidden... -> B`.
    pub constb: &'a [LayerParams<'a>],
    /// Path selector `L -> hidden... -> W` (logits).
    pub score: &'a [LayerParams<'a>],
}

/// Layer sizes of an MLP, input first: at most `MAX_HIDDEN_LAYERS + 2` entries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Sizes {
    v: [u16; MAX_HIDDEN_LAYERS + 2],
    len: u8,
}

impl Sizes {
    fn new(input: usize, hidden: &[u16], output: usize) -> Self {
        let mut v = [0u16; MAX_HIDDEN_LAYERS + 2];
        v[0] = input as u16;
        let h = hidden.len().min(MAX_HIDDEN_LAYERS);
        v[1..1 + h].copy_from_slice(&hidden[..h]);
        v[1 + h] = output as u16;
        Self {
            v,
            len: (h + 2) as u8,
        }
    }

    fn as_slice(&self) -> &[u16] {
        &self.v[..self.len as usize]
    }

    /// Bytes of all layers in `format`.
    fn bytes(&self, format: WeightFormat) -> usize {
        self.as_slice()
            .windows(2)
            .map(|w| format.layer_bytes(w[0] as usize, w[1] as usize))
            .sum()
    }
}

/// A validated adapter: its sizes and a view of its weight bytes.
#[derive(Clone, Copy, Debug)]
pub struct Adapter<'a> {
    arch: Arch,
    n_actions: u8,
    latent: u8,
    use_next_obs: bool,
    format: WeightFormat,
    encoder_sizes: Sizes,
    constw_sizes: Sizes,
    constb_sizes: Sizes,
    maps: [ActionMap; MAX_ACTIONS],
    encoder: &'a [u8],
    members: &'a [u8],
}

fn context_dim(n_obs: usize, n_actions: usize, use_next_obs: bool) -> usize {
    if use_next_obs {
        2 * n_obs + n_actions + 1
    } else {
        n_obs + n_actions + 1
    }
}

/// Reads a little-endian `f32` from four bytes.
#[inline(always)]
fn f32_at(c: &[u8]) -> f32 {
    match c {
        [a, b, c, d, ..] => f32::from_le_bytes([*a, *b, *c, *d]),
        _ => 0.0,
    }
}

/// Checks the frame (length, magic, version, checksum) and returns the payload.
fn check_frame(bytes: &[u8]) -> Result<&[u8], AdapterError> {
    let magic = bytes.get(..4);
    if magic.is_some_and(|m| m == crate::blob::MAGIC) {
        return Err(AdapterError::PolicyBank);
    }
    if magic.is_some_and(|m| m != ADAPTER_MAGIC) {
        return Err(AdapterError::BadMagic);
    }
    let Some(frame) = bytes.get(..ADAPTER_FRAME_LEN) else {
        return Err(AdapterError::Truncated);
    };
    let version = u16::from_le_bytes([frame[4], frame[5]]);
    if version != ADAPTER_VERSION {
        return Err(AdapterError::UnsupportedVersion { found: version });
    }
    // Reserved for a later version, which this one must not silently misread.
    if frame[6..8] != [0, 0] {
        return Err(AdapterError::InvalidHeader);
    }
    let len = u32::from_le_bytes([frame[8], frame[9], frame[10], frame[11]]) as usize;
    let crc = u32::from_le_bytes([frame[12], frame[13], frame[14], frame[15]]);
    let payload = &bytes[ADAPTER_FRAME_LEN..];
    if payload.len() < len {
        return Err(AdapterError::Truncated);
    }
    if payload.len() > len {
        return Err(AdapterError::TrailingBytes);
    }
    if crc32(payload) != crc {
        return Err(AdapterError::Checksum);
    }
    Ok(payload)
}

fn read_widths(bytes: &[u8], out: &mut [u16]) -> Result<(), AdapterError> {
    for (w, c) in out.iter_mut().zip(bytes.chunks_exact(2)) {
        let v = u16::from_le_bytes([c[0], c[1]]);
        if v == 0 || v as usize > MAX_HIDDEN {
            return Err(AdapterError::InvalidHeader);
        }
        *w = v;
    }
    Ok(())
}

impl<'a> Adapter<'a> {
    /// Validates `bytes` as an adapter: frame, checksum, header, every size, the payload length
    /// and every value (all finite). Any other input is an [`AdapterError`], never a panic.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, AdapterError> {
        let payload = check_frame(bytes)?;
        let Some(h) = payload.get(..FIXED_HEADER) else {
            return Err(AdapterError::Length);
        };
        let kind = ArchKind::from_index(h[0]).ok_or(AdapterError::InvalidHeader)?;
        let arch = Arch::new(kind, h[1] as usize).map_err(|_| AdapterError::InvalidHeader)?;
        let (n_actions, latent) = (h[2] as usize, h[3] as usize);
        if n_actions == 0 || n_actions > MAX_ACTIONS || latent == 0 || latent > MAX_LATENT {
            return Err(AdapterError::InvalidHeader);
        }
        let format = WeightFormat::from_byte(h[4]).ok_or(AdapterError::InvalidHeader)?;
        if h[5] & !FLAG_NEXT_OBS != 0 {
            return Err(AdapterError::InvalidHeader);
        }
        let use_next_obs = h[5] & FLAG_NEXT_OBS != 0;
        let (e, g) = (h[6] as usize, h[7] as usize);
        if e > MAX_HIDDEN_LAYERS || g > MAX_HIDDEN_LAYERS {
            return Err(AdapterError::InvalidHeader);
        }
        let header_len = FIXED_HEADER + 2 * (e + g) + 8 * n_actions;
        let Some(rest) = payload.get(FIXED_HEADER..header_len) else {
            return Err(AdapterError::Length);
        };
        let (mut enc_h, mut gen_h) = ([0u16; MAX_HIDDEN_LAYERS], [0u16; MAX_HIDDEN_LAYERS]);
        read_widths(&rest[..2 * e], &mut enc_h[..e])?;
        read_widths(&rest[2 * e..2 * (e + g)], &mut gen_h[..g])?;
        let mut maps = [ActionMap::UNIT; MAX_ACTIONS];
        for (m, c) in maps.iter_mut().zip(rest[2 * (e + g)..].chunks_exact(8)) {
            let (low, high) = (f32_at(&c[..4]), f32_at(&c[4..]));
            if !(low.is_finite() && high.is_finite() && low < high) {
                return Err(AdapterError::NonFinite);
            }
            *m = ActionMap { low, high };
        }
        let n = arch.n_inputs();
        let encoder_sizes = Sizes::new(
            context_dim(n, n_actions, use_next_obs),
            &enc_h[..e],
            2 * latent,
        );
        let constw_sizes = Sizes::new(latent, &gen_h[..g], arch.num_weights());
        let constb_sizes = Sizes::new(latent, &gen_h[..g], arch.num_biases());
        let f = format;
        let member = 2 * constw_sizes.bytes(f) + constb_sizes.bytes(f);
        let total = encoder_sizes.bytes(f) + n_actions * member;
        // At most a few tens of MB: the sizes are bounded above, so no overflow.
        let weights = &payload[header_len..];
        if weights.len() != total {
            return Err(AdapterError::Length);
        }
        let (encoder, members) = weights.split_at(encoder_sizes.bytes(f));
        let finite = |bytes: &[u8], sizes: &Sizes| match f {
            WeightFormat::F32 => bytes.chunks_exact(4).all(|c| f32_at(c).is_finite()),
            WeightFormat::Int8 => all_layers(bytes, sizes, |scale, _, biases| {
                scale.is_finite()
                    && scale >= 0.0
                    && biases.chunks_exact(4).all(|c| f32_at(c).is_finite())
            }),
        };
        if !finite(encoder, &encoder_sizes) {
            return Err(AdapterError::NonFinite);
        }
        for m in members.chunks_exact(member.max(1)) {
            let (w, rest) = m.split_at(constw_sizes.bytes(f));
            let (b, s) = rest.split_at(constb_sizes.bytes(f));
            if !(finite(w, &constw_sizes) && finite(b, &constb_sizes) && finite(s, &constw_sizes)) {
                return Err(AdapterError::NonFinite);
            }
        }
        Ok(Self {
            arch,
            n_actions: n_actions as u8,
            latent: latent as u8,
            use_next_obs,
            format,
            encoder_sizes,
            constw_sizes,
            constb_sizes,
            maps,
            encoder,
            members,
        })
    }

    /// The symbolic network's architecture.
    pub fn arch(&self) -> &Arch {
        &self.arch
    }

    /// Observation size.
    pub fn n_obs(&self) -> usize {
        self.arch.n_inputs()
    }

    /// Action dimensions.
    pub fn n_actions(&self) -> usize {
        self.n_actions as usize
    }

    /// Latent size.
    pub fn latent_dim(&self) -> usize {
        self.latent as usize
    }

    /// Whether context rows hold the next observation.
    pub fn use_next_obs(&self) -> bool {
        self.use_next_obs
    }

    /// How the weights are stored.
    pub fn format(&self) -> WeightFormat {
        self.format
    }

    /// Size of one context row.
    pub fn context_dim(&self) -> usize {
        self.encoder_sizes.v[0] as usize
    }

    /// The action maps, one per action dimension.
    pub fn maps(&self) -> &[ActionMap] {
        &self.maps[..self.n_actions()]
    }

    /// Hidden widths of the encoder.
    pub fn encoder_hidden(&self) -> &[u16] {
        let s = self.encoder_sizes.as_slice();
        &s[1..s.len() - 1]
    }

    /// Hidden widths of each generator network.
    pub fn generator_hidden(&self) -> &[u16] {
        let s = self.constw_sizes.as_slice();
        &s[1..s.len() - 1]
    }

    /// Bytes of weights (encoder and generator), for size reports.
    pub fn weight_bytes(&self) -> usize {
        self.encoder.len() + self.members.len()
    }

    /// The encoder on one context row: writes the row's Gaussian factor, `L` means and `L`
    /// variances `max(softplus(raw), 1e-7)` (the trainer's factor). `row` must hold
    /// [`Adapter::context_dim`] values and `mu`, `var` [`Adapter::latent_dim`] each.
    pub fn encode_row(&self, row: &[f32], mu: &mut [f32], var: &mut [f32]) -> bool {
        let l = self.latent_dim();
        if row.len() != self.context_dim() || mu.len() != l || var.len() != l {
            return false;
        }
        let mut out = [0.0f32; 2 * MAX_LATENT];
        // The host's plain forward skips zero inputs; so does this one, for the same bits.
        mlp_forward(
            self.encoder,
            &self.encoder_sizes,
            self.format,
            row,
            &mut out[..2 * l],
            true,
        );
        for (m, o) in mu.iter_mut().zip(&out[..l]) {
            *m = *o;
        }
        for (v, o) in var.iter_mut().zip(&out[l..2 * l]) {
            *v = softplus(*o).max(MIN_VAR);
        }
        true
    }

    /// Runs generator network `net` (0: coefficients, 1: biases, 2: selection logits) of action
    /// dimension `dim` on latent `z` into `out` (W, B and W values). False on wrong sizes.
    pub fn generator(&self, dim: usize, net: usize, z: &[f32], out: &mut [f32]) -> bool {
        let f = self.format;
        let (w, b) = (self.constw_sizes.bytes(f), self.constb_sizes.bytes(f));
        let member = 2 * w + b;
        let (offset, sizes) = match net {
            0 => (0, &self.constw_sizes),
            1 => (w, &self.constb_sizes),
            2 => (w + b, &self.constw_sizes),
            _ => return false,
        };
        let s = sizes.as_slice();
        if dim >= self.n_actions()
            || z.len() != self.latent_dim()
            || out.len() != s[s.len() - 1] as usize
        {
            return false;
        }
        let start = dim * member + offset;
        let Some(bytes) = self.members.get(start..start + sizes.bytes(f)) else {
            return false;
        };
        // The host's generator forward (the ensembles' row forward) skips nothing.
        mlp_forward(bytes, sizes, f, z, out, false);
        true
    }
}

/// Lower clamp of each factor's variance, as the trainer clamps it.
pub const MIN_VAR: f32 = 1e-7;

/// PyTorch's softplus (threshold 20), as the trainer computes it.
#[inline]
pub fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else {
        libm::log1pf(libm::expf(x))
    }
}

/// An MLP with ReLU between layers, weights read from `bytes` (validated sizes): each layer
/// starts every output at its bias and adds `x_i * w_io` input by input, as the host's plain
/// forward does (so the sums run in the same order). `out` gets the last layer.
fn mlp_forward(
    bytes: &[u8],
    sizes: &Sizes,
    format: WeightFormat,
    input: &[f32],
    out: &mut [f32],
    skip_zero: bool,
) {
    let s = sizes.as_slice();
    let layers = s.len() - 1;
    let mut bufs = [[0.0f32; MAX_HIDDEN]; 2];
    let mut pos = 0usize;
    for l in 0..layers {
        let (fi, fo) = (s[l] as usize, s[l + 1] as usize);
        let (scale, w_start, w_len) = match format {
            WeightFormat::F32 => (1.0, pos, 4 * fi * fo),
            WeightFormat::Int8 => (f32_at(bytes.get(pos..).unwrap_or(&[])), pos + 4, fi * fo),
        };
        let w = bytes.get(w_start..w_start + w_len).unwrap_or(&[]);
        let b_start = w_start + w_len;
        let b = bytes.get(b_start..b_start + 4 * fo).unwrap_or(&[]);
        pos = b_start + 4 * fo;
        let [a, c] = &mut bufs;
        let (cur, next): (&[f32], &mut [f32]) = if l == 0 {
            (input, if layers == 1 { &mut *out } else { &mut a[..fo] })
        } else {
            let (src, dst) = if l % 2 == 1 { (&*a, c) } else { (&*c, a) };
            let dst: &mut [f32] = if l + 1 == layers {
                &mut *out
            } else {
                &mut dst[..fo]
            };
            (&src[..fi], dst)
        };
        for (o, bv) in next.iter_mut().zip(b.chunks_exact(4)) {
            *o = f32_at(bv);
        }
        match format {
            WeightFormat::F32 => {
                for (&xi, row) in cur.iter().zip(w.chunks_exact(4 * fo)) {
                    if skip_zero && xi == 0.0 {
                        continue;
                    }
                    for (o, wv) in next.iter_mut().zip(row.chunks_exact(4)) {
                        *o += xi * f32_at(wv);
                    }
                }
            }
            WeightFormat::Int8 => {
                for (&xi, row) in cur.iter().zip(w.chunks_exact(fo)) {
                    if skip_zero && xi == 0.0 {
                        continue;
                    }
                    for (o, q) in next.iter_mut().zip(row) {
                        *o += xi * (f32::from(*q as i8) * scale);
                    }
                }
            }
        }
        if l + 1 < layers {
            next.iter_mut().for_each(|v| *v = v.max(0.0));
        }
    }
}

/// Whether `ok(scale, weights, biases)` holds for every int8 layer of `bytes` (validated length).
fn all_layers(bytes: &[u8], sizes: &Sizes, ok: impl Fn(f32, &[u8], &[u8]) -> bool) -> bool {
    let mut pos = 0usize;
    sizes.as_slice().windows(2).all(|w| {
        let (fi, fo) = (w[0] as usize, w[1] as usize);
        let len = WeightFormat::Int8.layer_bytes(fi, fo);
        let layer = bytes.get(pos..pos + len);
        pos += len;
        layer.is_some_and(|l| {
            let (s, rest) = l.split_at(4);
            let (weights, biases) = rest.split_at(fi * fo);
            ok(f32_at(s), weights, biases)
        })
    })
}

struct Writer<'b> {
    buf: &'b mut [u8],
    pos: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) -> Result<(), AdapterError> {
        let dst = self
            .buf
            .get_mut(self.pos..self.pos + b.len())
            .ok_or(AdapterError::BufferTooSmall)?;
        dst.copy_from_slice(b);
        self.pos += b.len();
        Ok(())
    }

    fn floats(&mut self, v: &[f32]) -> Result<(), AdapterError> {
        for x in v {
            if !x.is_finite() {
                return Err(AdapterError::NonFinite);
            }
            self.bytes(&x.to_le_bytes())?;
        }
        Ok(())
    }

    fn layers(
        &mut self,
        sizes: &Sizes,
        format: WeightFormat,
        layers: &[LayerParams<'_>],
    ) -> Result<(), AdapterError> {
        let s = sizes.as_slice();
        if layers.len() + 1 != s.len() {
            return Err(AdapterError::Shape);
        }
        for (l, p) in layers.iter().enumerate() {
            let (fi, fo) = (s[l] as usize, s[l + 1] as usize);
            if p.weights.len() != fi * fo || p.biases.len() != fo {
                return Err(AdapterError::Shape);
            }
            match format {
                WeightFormat::F32 => self.floats(p.weights)?,
                WeightFormat::Int8 => {
                    if p.weights.iter().any(|w| !w.is_finite()) {
                        return Err(AdapterError::NonFinite);
                    }
                    let max = p.weights.iter().fold(0.0f32, |m, w| m.max(w.abs()));
                    let scale = max / 127.0;
                    self.floats(&[scale])?;
                    for w in p.weights {
                        // Symmetric rounding to the nearest step; |w| <= max keeps it in range.
                        let q = if scale > 0.0 {
                            libm::roundf(w / scale).clamp(-127.0, 127.0) as i8
                        } else {
                            0
                        };
                        self.bytes(&[q as u8])?;
                    }
                }
            }
            self.floats(p.biases)?;
        }
        Ok(())
    }
}

fn spec_header(spec: &AdapterSpec<'_>) -> Result<(Sizes, Sizes, Sizes), AdapterError> {
    let (a, l) = (spec.n_actions, spec.latent_dim);
    let (e, g) = (spec.encoder_hidden, spec.generator_hidden);
    if a == 0 || a > MAX_ACTIONS || l == 0 || l > MAX_LATENT || spec.maps.len() != a {
        return Err(AdapterError::InvalidHeader);
    }
    if e.len() > MAX_HIDDEN_LAYERS || g.len() > MAX_HIDDEN_LAYERS {
        return Err(AdapterError::InvalidHeader);
    }
    if e.iter().chain(g).any(|&w| w == 0 || w > MAX_HIDDEN) {
        return Err(AdapterError::InvalidHeader);
    }
    let widths = |h: &[usize]| {
        let mut v = [0u16; MAX_HIDDEN_LAYERS];
        for (d, s) in v.iter_mut().zip(h) {
            *d = *s as u16;
        }
        v
    };
    let (eh, gh) = (widths(e), widths(g));
    let n = spec.arch.n_inputs();
    Ok((
        Sizes::new(context_dim(n, a, spec.use_next_obs), &eh[..e.len()], 2 * l),
        Sizes::new(l, &gh[..g.len()], spec.arch.num_weights()),
        Sizes::new(l, &gh[..g.len()], spec.arch.num_biases()),
    ))
}

/// The encoded size of an adapter of `spec`, in bytes.
pub fn encoded_len(spec: &AdapterSpec<'_>) -> Result<usize, AdapterError> {
    let (enc, w, b) = spec_header(spec)?;
    let header = FIXED_HEADER
        + 2 * (spec.encoder_hidden.len() + spec.generator_hidden.len())
        + 8 * spec.n_actions;
    let f = spec.format;
    let weights = enc.bytes(f) + spec.n_actions * (2 * w.bytes(f) + b.bytes(f));
    Ok(ADAPTER_FRAME_LEN + header + weights)
}

/// Encodes an adapter into `buf` (at least [`encoded_len`] bytes), returning the bytes written.
/// `encoder` holds the encoder's layers, `members` one entry per action dimension.
pub fn encode(
    spec: &AdapterSpec<'_>,
    encoder: &[LayerParams<'_>],
    members: &[MemberParams<'_>],
    buf: &mut [u8],
) -> Result<usize, AdapterError> {
    let (enc, w, b) = spec_header(spec)?;
    if members.len() != spec.n_actions {
        return Err(AdapterError::Shape);
    }
    if buf.len() < ADAPTER_FRAME_LEN {
        return Err(AdapterError::BufferTooSmall);
    }
    let (frame, payload) = buf.split_at_mut(ADAPTER_FRAME_LEN);
    let mut wr = Writer {
        buf: payload,
        pos: 0,
    };
    let flags = if spec.use_next_obs { FLAG_NEXT_OBS } else { 0 };
    wr.bytes(&[
        spec.arch.kind() as u8,
        spec.arch.n_inputs() as u8,
        spec.n_actions as u8,
        spec.latent_dim as u8,
        spec.format.byte(),
        flags,
        spec.encoder_hidden.len() as u8,
        spec.generator_hidden.len() as u8,
    ])?;
    for &h in spec.encoder_hidden.iter().chain(spec.generator_hidden) {
        wr.bytes(&(h as u16).to_le_bytes())?;
    }
    for m in spec.maps {
        if !(m.low.is_finite() && m.high.is_finite() && m.low < m.high) {
            return Err(AdapterError::NonFinite);
        }
        wr.floats(&[m.low, m.high])?;
    }
    let f = spec.format;
    wr.layers(&enc, f, encoder)?;
    for m in members {
        wr.layers(&w, f, m.constw)?;
        wr.layers(&b, f, m.constb)?;
        wr.layers(&w, f, m.score)?;
    }
    let len = wr.pos;
    let crc = crc32(&payload[..len]);
    frame[0..4].copy_from_slice(&ADAPTER_MAGIC);
    frame[4..6].copy_from_slice(&ADAPTER_VERSION.to_le_bytes());
    frame[6..8].copy_from_slice(&[0, 0]);
    frame[8..12].copy_from_slice(&(len as u32).to_le_bytes());
    frame[12..16].copy_from_slice(&crc.to_le_bytes());
    Ok(ADAPTER_FRAME_LEN + len)
}
