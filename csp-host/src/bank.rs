//! Policy banks on the host: building them from generated CSP coefficients, reading and writing
//! blob files, describing them, and generating `no_std` Rust and C99 code from them.

use crate::io::write_atomic;
use csp_core::arch::Arch;
use csp_core::bank::{ActionMap, CONST_SRC, Context, PolicyBank, Program, Unit};
use csp_core::blob::BlobError;
use csp_core::dense::NetworkParams;
use csp_core::ops::Op;
use std::fmt::Write as _;
use std::path::Path;

/// The bank type the host builds and reads: up to 128 policies sharing 8192 entries per pool
/// (about 430 KB, always boxed; a Walker-sized policy uses about 500 pool entries).
pub type HostBank = PolicyBank<128, 8192>;

/// Errors of bank files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BankError {
    /// File-system failure.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The bytes are not a valid bank.
    #[error("{path}: {source}{hint}")]
    Blob {
        /// The file.
        path: String,
        /// What is wrong.
        source: BlobError,
        /// A hint at what the file is instead.
        hint: String,
    },
    /// A policy could not be compiled into the bank.
    #[error("compiling context {id}: {source}")]
    Compile {
        /// The context id.
        id: u32,
        /// The cause.
        source: csp_core::CompileError,
    },
}

/// One policy to put in a bank: its context and, per action dimension, weights, mask and biases
/// in csp-core's flat layout (dimension after dimension).
pub struct BankEntry<'a> {
    /// Context id (the task id).
    pub id: u32,
    /// The task's parameter values.
    pub values: &'a [f32],
    /// `A x W` generated weights.
    pub weights: &'a [f32],
    /// `A x W` mask.
    pub mask: &'a [bool],
    /// `A x B` biases.
    pub biases: &'a [f32],
}

/// Compiles `entries` into a new bank.
pub fn build_bank(
    arch: &Arch,
    action_maps: &[ActionMap],
    entries: &[BankEntry<'_>],
) -> Result<Box<HostBank>, BankError> {
    let a = action_maps.len();
    let mut bank = Box::new(HostBank::new(*arch, a).map_err(|e| BankError::Compile {
        id: 0,
        source: e.into(),
    })?);
    let (w, b) = (arch.num_weights(), arch.num_biases());
    for e in entries {
        let nets: Vec<NetworkParams<'_>> = (0..a)
            .map(|d| NetworkParams {
                weights: &e.weights[d * w..(d + 1) * w],
                mask: &e.mask[d * w..(d + 1) * w],
                biases: &e.biases[d * b..(d + 1) * b],
            })
            .collect();
        let mut values = heapless::Vec::new();
        for v in e.values.iter().take(csp_core::bank::MAX_CONTEXT_VALUES) {
            let _ = values.push(*v);
        }
        bank.push_compiled(arch, Context { id: e.id, values }, &nets, action_maps)
            .map_err(|source| BankError::Compile { id: e.id, source })?;
    }
    Ok(bank)
}

/// One SplitMix64 step as a uniform in `[0, 1)`: a tiny deterministic generator for test data.
pub fn splitmix_unit(state: &mut u64) -> f32 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
}

/// A bank of `policies` random sparse policies (weights U(-1.5, 1.5), each path on with
/// probability `density`, biases U(-1, 1); action boxes [-1, 1] and [0, 3] alternating), for
/// tests, benchmarks and fuzzing seeds.
pub fn random_bank(
    kind: csp_core::ArchKind,
    n_obs: usize,
    n_actions: usize,
    policies: usize,
    density: f32,
    seed: u64,
) -> Box<HostBank> {
    let arch = Arch::new(kind, n_obs).expect("n_obs within csp-core's capacity");
    let (w, b) = (arch.num_weights(), arch.num_biases());
    let mut r = seed;
    let mut data = Vec::new();
    for _ in 0..policies {
        let weights: Vec<f32> = (0..n_actions * w)
            .map(|_| splitmix_unit(&mut r) * 3.0 - 1.5)
            .collect();
        let mask: Vec<bool> = (0..n_actions * w)
            .map(|_| splitmix_unit(&mut r) < density)
            .collect();
        let biases: Vec<f32> = (0..n_actions * b)
            .map(|_| splitmix_unit(&mut r) * 2.0 - 1.0)
            .collect();
        data.push((weights, mask, biases));
    }
    let entries: Vec<BankEntry<'_>> = data
        .iter()
        .enumerate()
        .map(|(i, (w, m, b))| BankEntry {
            id: 10 + i as u32,
            values: &[],
            weights: w,
            mask: m,
            biases: b,
        })
        .collect();
    let maps: Vec<ActionMap> = (0..n_actions)
        .map(|d| {
            if d % 2 == 0 {
                ActionMap::UNIT
            } else {
                ActionMap { low: 0.0, high: 3.0 }
            }
        })
        .collect();
    build_bank(&arch, &maps, &entries).expect("random banks fit the host capacity")
}

/// The blob bytes of `bank`.
pub fn encode(bank: &HostBank) -> Vec<u8> {
    let mut buf = vec![0u8; bank.encoded_len_bound()];
    // The bound is an upper bound of the encoded size, so encoding cannot run out of room.
    let n = bank.encode(&mut buf).expect("buffer sized by encoded_len_bound");
    buf.truncate(n);
    buf
}

/// Writes `bank` to `path` atomically.
pub fn write_bank(path: &Path, bank: &HostBank) -> Result<(), BankError> {
    write_atomic(path, &encode(bank)).map_err(|source| BankError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Reads and validates a bank file. The error names what the file is when it is no bank.
pub fn read_bank(path: &Path) -> Result<Box<HostBank>, BankError> {
    let bytes = std::fs::read(path).map_err(|source| BankError::Io {
        path: path.display().to_string(),
        source,
    })?;
    let mut bank = Box::new(HostBank::new(
        Arch::new(csp_core::ArchKind::Arranged0, 1).expect("valid"),
        1,
    )
    .expect("valid"));
    bank.decode_into(&bytes).map_err(|source| {
        let hint = match source {
            BlobError::BadMagic => describe_foreign(&bytes),
            _ => String::new(),
        };
        BankError::Blob {
            path: path.display().to_string(),
            source,
            hint,
        }
    })?;
    Ok(bank)
}

fn describe_foreign(bytes: &[u8]) -> String {
    let head = &bytes[..bytes.len().min(16)];
    if head.starts_with(b"CSPCKPT") || head.starts_with(b"CSPC") {
        " (this is a training checkpoint: export it with `csp export RUN_DIR`)".into()
    } else if head.first().is_some_and(|b| *b == b'{' || *b == b'[') {
        " (this looks like a JSON file)".into()
    } else if head.is_empty() {
        " (the file is empty)".into()
    } else {
        String::new()
    }
}

/// A text description of every policy: context, formula per action dimension, selected paths and
/// costs.
pub fn describe(bank: &HostBank, names: &[&str], param_names: &[String]) -> String {
    let mut s = String::new();
    let h = bank.header();
    let _ = writeln!(
        s,
        "policy bank: {} policies, arch {} (n = {}), {} action dim(s)",
        bank.len(),
        h.arch.kind().name(),
        h.arch.n_inputs(),
        bank.n_actions()
    );
    for p in bank.iter() {
        let ctx = p.context();
        let _ = write!(s, "\ncontext {}", ctx.id);
        for (i, v) in ctx.values.iter().enumerate() {
            let name = param_names.get(i).map(String::as_str).unwrap_or("value");
            let _ = write!(s, " {name}={v:.4}");
        }
        let _ = writeln!(s);
        for d in 0..bank.n_actions() {
            if let (Some(e), Some(c), Some(paths)) =
                (p.expression(d, names), p.cost(d), p.selected_paths(d))
            {
                let _ = writeln!(s, "  a{d} = {e}");
                let _ = writeln!(
                    s,
                    "       selected paths {paths}; {} FLOPs ({} add, {} mul, {} div), {} transcendental + 1 tanh",
                    c.flops(),
                    c.adds,
                    c.muls,
                    c.divs,
                    c.transcendental
                );
            }
        }
    }
    s
}

/// Per action dimension, the number of selected paths in each policy of the bank.
pub fn selected_path_table(bank: &HostBank) -> Vec<Vec<usize>> {
    bank.iter()
        .map(|p| (0..bank.n_actions()).filter_map(|d| p.selected_paths(d)).collect())
        .collect()
}

/// Target language of [`codegen`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Lang {
    /// `no_std` Rust using the `libm` crate (bit-identical to csp-core).
    Rust,
    /// C99 using `<math.h>` (within the platform libm's rounding of csp-core).
    C,
}

fn lit(v: f32, lang: Lang) -> String {
    if v.is_nan() || v.is_infinite() {
        // Banks hold finite values only (validated); keep the generated code valid regardless.
        return match lang {
            Lang::Rust => "0.0f32".into(),
            Lang::C => "0.0f".into(),
        };
    }
    let mut s = format!("{v:?}");
    if !s.contains('.') && !s.contains('e') {
        s.push_str(".0");
    }
    match lang {
        Lang::Rust => format!("({s}f32)"),
        Lang::C => format!("({s}f)"),
    }
}

struct Gen<'a> {
    lang: Lang,
    bank: &'a HostBank,
    out: String,
}

impl Gen<'_> {
    fn unit_expr(&self, u: &Unit) -> String {
        // The same additions in the same order as csp-core: init, each term, then the bias.
        let mut e = lit(u.init, self.lang);
        let s = u.first_term as usize;
        for t in &self.bank.terms()[s..s + u.n_terms as usize] {
            if t.src == CONST_SRC {
                e = format!("({e} + {})", lit(t.coef, self.lang));
            } else {
                e = format!("({e} + {} * v[{}])", lit(t.coef, self.lang), t.src);
            }
        }
        format!("({e} + {})", lit(u.bias, self.lang))
    }

    fn program(&mut self, fname: &str, prog: &Program) {
        let n = self.bank.n_obs();
        let slots = n + prog.n_nodes as usize;
        let units = self.bank.units();
        let nodes = self.bank.nodes();
        match self.lang {
            Lang::Rust => {
                let _ = writeln!(self.out, "#[inline]\nfn {fname}(obs: &[f32; {n}]) -> f32 {{");
                let _ = writeln!(self.out, "    let mut v = [0.0f32; {slots}];");
                let _ = writeln!(self.out, "    v[..{n}].copy_from_slice(obs);");
            }
            Lang::C => {
                let _ = writeln!(self.out, "static float {fname}(const float obs[{n}]) {{");
                let _ = writeln!(self.out, "    float v[{slots}];");
                let _ = writeln!(self.out, "    for (int i = 0; i < {n}; i++) v[i] = obs[i];");
                let _ = writeln!(self.out, "    (void)v;");
            }
        }
        for i in 0..prog.n_nodes as usize {
            let node = nodes[prog.first_node as usize + i];
            let args: Vec<String> = (0..node.op.arity())
                .map(|a| self.unit_expr(&units[node.first_unit as usize + a]))
                .collect();
            let f = op_fn(node.op);
            let _ = writeln!(self.out, "    v[{}] = {f}({});", n + i, args.join(", "));
        }
        let out = self.unit_expr(&units[prog.output_unit as usize]);
        let _ = match self.lang {
            Lang::Rust => writeln!(self.out, "    {out}"),
            Lang::C => writeln!(self.out, "    return {out};"),
        };
        let _ = writeln!(self.out, "}}\n");
    }
}

fn op_fn(op: Op) -> &'static str {
    match op {
        Op::Mul => "csp_smul",
        Op::Div => "csp_sdiv",
        Op::Log => "csp_slog",
        Op::Exp => "csp_sexp",
        Op::Sin => "csp_sin",
        Op::Cos => "csp_cos",
        Op::Identity => "csp_id",
        Op::IfElse => "csp_ifelse",
        Op::Tanh => "csp_tanh",
        Op::Relu => "csp_relu",
    }
}

const RUST_PRELUDE: &str = r#"// Generated by `csp codegen`: the policies of a CSP bank as plain functions. Same operations in
// the same order as csp-core's evaluation, with the `libm` crate, so the actions are bit-identical.
#![allow(clippy::all, unused_parens, unused_variables, unused_mut, dead_code)]

#[inline] fn clip(x: f32, lo: f32, hi: f32) -> f32 { if x < lo { lo } else if x > hi { hi } else { x } }
#[inline] fn csp_smul(a: f32, b: f32) -> f32 { clip(a, -100.0, 100.0) * clip(b, -100.0, 100.0) }
#[inline] fn csp_sdiv(a: f32, b: f32) -> f32 { if b >= 0.01 { a / b } else { 0.0 } }
#[inline] fn csp_slog(x: f32) -> f32 { libm::logf(if x < 0.001 { 0.001 } else { x }) }
#[inline] fn csp_sexp(x: f32) -> f32 { libm::expf(clip(x, -10.0, 4.0)) }
#[inline] fn csp_sin(x: f32) -> f32 { libm::sinf(x) }
#[inline] fn csp_cos(x: f32) -> f32 { libm::cosf(x) }
#[inline] fn csp_id(x: f32) -> f32 { x }
#[inline] fn csp_tanh(x: f32) -> f32 { libm::tanhf(x) }
#[inline] fn csp_relu(x: f32) -> f32 { if x > 0.0 { x } else { 0.0 } }
#[inline] fn csp_ifelse(c: f32, a: f32, b: f32) -> f32 { let s = 1.0 / (1.0 + libm::expf(-c)); s * a + (1.0 - s) * b }
#[inline] fn csp_map(a: f32, low: f32, high: f32) -> f32 {
    let a = clip(a, -1.0, 1.0);
    let y = if low == -high { a * high } else { low + (a + 1.0) * 0.5 * (high - low) };
    clip(y, low, high)
}
"#;

const C_PRELUDE: &str = r#"/* Generated by `csp codegen`: the policies of a CSP bank as plain C99 functions. Same operations
 * in the same order as csp-core's evaluation; compile with -ffp-contract=off (no fused
 * multiply-add). Transcendental functions come from the platform's <math.h>, so results agree with
 * csp-core to within that library's rounding. */
#include <math.h>
#include <stdint.h>

static inline float csp_clip(float x, float lo, float hi) { return x < lo ? lo : (x > hi ? hi : x); }
static inline float csp_smul(float a, float b) { return csp_clip(a, -100.0f, 100.0f) * csp_clip(b, -100.0f, 100.0f); }
static inline float csp_sdiv(float a, float b) { return b >= 0.01f ? a / b : 0.0f; }
static inline float csp_slog(float x) { return logf(x < 0.001f ? 0.001f : x); }
static inline float csp_sexp(float x) { return expf(csp_clip(x, -10.0f, 4.0f)); }
static inline float csp_sin(float x) { return sinf(x); }
static inline float csp_cos(float x) { return cosf(x); }
static inline float csp_id(float x) { return x; }
static inline float csp_tanh(float x) { return tanhf(x); }
static inline float csp_relu(float x) { return x > 0.0f ? x : 0.0f; }
static inline float csp_ifelse(float c, float a, float b) { float s = 1.0f / (1.0f + expf(-c)); return s * a + (1.0f - s) * b; }
static inline float csp_map(float a, float low, float high) {
    a = csp_clip(a, -1.0f, 1.0f);
    float y = (low == -high) ? a * high : low + (a + 1.0f) * 0.5f * (high - low);
    return csp_clip(y, low, high);
}
"#;

/// Generates the bank as code: one function per context and action dimension, one `act` per
/// context, and a dispatcher `csp_act(context_id, obs, out)` that returns false for an unknown
/// context.
pub fn codegen(bank: &HostBank, lang: Lang) -> String {
    let mut g = Gen {
        lang,
        bank,
        out: String::new(),
    };
    g.out.push_str(match lang {
        Lang::Rust => RUST_PRELUDE,
        Lang::C => C_PRELUDE,
    });
    g.out.push('\n');
    let n = bank.n_obs();
    let a = bank.n_actions();
    for p in bank.iter() {
        let id = p.context().id;
        for d in 0..a {
            if let Some(prog) = p.program(d) {
                let prog = *prog;
                g.program(&format!("csp_ctx{id}_a{d}"), &prog);
            }
        }
        match lang {
            Lang::Rust => {
                let _ = writeln!(g.out, "/// The action of context {id}.\npub fn csp_ctx{id}(obs: &[f32; {n}], out: &mut [f32; {a}]) {{");
            }
            Lang::C => {
                let _ = writeln!(g.out, "void csp_ctx{id}(const float obs[{n}], float out[{a}]) {{");
            }
        }
        for d in 0..a {
            let m = p.program(d).map(|p| p.map).unwrap_or(ActionMap::UNIT);
            let call = format!(
                "csp_map(csp_tanh(csp_ctx{id}_a{d}(obs)), {}, {})",
                lit(m.low, lang),
                lit(m.high, lang)
            );
            let _ = writeln!(g.out, "    out[{d}] = {call};");
        }
        let _ = writeln!(g.out, "}}\n");
    }
    match lang {
        Lang::Rust => {
            let _ = writeln!(g.out, "/// Acts with the policy of `context`; `false` for an unknown context.\npub fn csp_act(context: u32, obs: &[f32; {n}], out: &mut [f32; {a}]) -> bool {{\n    match context {{");
            for p in bank.iter() {
                let id = p.context().id;
                let _ = writeln!(g.out, "        {id} => csp_ctx{id}(obs, out),");
            }
            let _ = writeln!(g.out, "        _ => return false,\n    }}\n    true\n}}");
        }
        Lang::C => {
            let _ = writeln!(g.out, "/* Acts with the policy of `context`; returns 0 for an unknown context. */\nint csp_act(uint32_t context, const float obs[{n}], float out[{a}]) {{\n    switch (context) {{");
            for p in bank.iter() {
                let id = p.context().id;
                let _ = writeln!(g.out, "    case {id}u: csp_ctx{id}(obs, out); return 1;");
            }
            let _ = writeln!(g.out, "    default: return 0;\n    }}\n}}");
        }
    }
    g.out
}
