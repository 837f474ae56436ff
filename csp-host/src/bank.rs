//! Policy banks on the host: building them from generated CSP coefficients, reading and writing
//! blob files, describing them, and generating `no_std` Rust and C99 code from them.

use crate::io::write_atomic;
use csp_core::arch::Arch;
use csp_core::bank::{ActionMap, Context};
use csp_core::blob::BlobError;
use csp_core::dense::NetworkParams;
use std::fmt::Write as _;
use std::path::Path;

/// The bank type the host builds and reads (csp-core declares it, so that tools that decode
/// exported banks with csp-core alone share its capacity).
pub use csp_core::bank::HostBank;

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
    /// The bank is full: its policies or its shared pools ([`HostBank`]'s capacity) hold no
    /// more.
    #[error(
        "the bank is full at context {id}, after {policies} policies (a bank holds up to {} \
         policies sharing {} entries per pool): export fewer tasks (for example `--tasks test`) \
         or a sparser policy (a smaller `csp.target_ratio`)",
        HostBank::POLICY_CAPACITY,
        HostBank::POOL_CAPACITY
    )]
    Full {
        /// The context that did not fit.
        id: u32,
        /// How many policies the bank holds.
        policies: usize,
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
            .map_err(|source| match source {
                csp_core::CompileError::Capacity(
                    csp_core::CapacityError::Pool | csp_core::CapacityError::Policies,
                ) => BankError::Full {
                    id: e.id,
                    policies: bank.len(),
                },
                source => BankError::Compile { id: e.id, source },
            })?;
    }
    Ok(bank)
}

/// The blob bytes of `bank`.
pub fn encode(bank: &HostBank) -> Vec<u8> {
    let mut buf = vec![0u8; bank.encoded_len_bound()];
    // The bound is an upper bound of the encoded size, so encoding cannot run out of room.
    let n = bank
        .encode(&mut buf)
        .expect("buffer sized by encoded_len_bound");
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
    let mut bank = Box::new(HostBank::empty());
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
        .map(|p| {
            (0..bank.n_actions())
                .filter_map(|d| p.selected_paths(d))
                .collect()
        })
        .collect()
}

/// Target language of [`codegen`].
pub use csp_core::codegen::Lang;

/// Generates the bank as code (see [`csp_core::codegen`]).
pub fn codegen(bank: &HostBank, lang: Lang) -> String {
    let mut out = String::new();
    csp_core::codegen::write(bank, lang, &mut out).expect("writing to a String cannot fail");
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use csp_core::ArchKind;

    #[test]
    fn a_full_bank_says_so_and_what_to_do() {
        let arch = Arch::new(ArchKind::Arranged0, 17).unwrap();
        let maps = [ActionMap::UNIT; 6];
        let (w, b) = (arch.num_weights(), arch.num_biases());
        let weights = vec![0.25f32; 6 * w];
        // Every fifth weight: a HalfCheetah-sized policy with many paths.
        let mask: Vec<bool> = (0..6 * w).map(|i| i % 5 == 0).collect();
        let biases = vec![0.1f32; 6 * b];
        let entries: Vec<BankEntry<'_>> = (0..HostBank::POLICY_CAPACITY as u32)
            .map(|id| BankEntry {
                id,
                values: &[],
                weights: &weights,
                mask: &mask,
                biases: &biases,
            })
            .collect();
        // They fill the pools long before the 128 policies.
        let Err(BankError::Full { id, policies }) = build_bank(&arch, &maps, &entries) else {
            panic!("dense policies should fill the bank");
        };
        assert_eq!(id as usize, policies);
        assert!(
            policies > 0 && policies < HostBank::POLICY_CAPACITY,
            "{policies}"
        );
        let message = BankError::Full { id, policies }.to_string();
        assert!(message.contains("--tasks test"), "{message}");
        assert!(
            message.contains("up to 128 policies sharing 8192 entries per pool"),
            "{message}"
        );
        // Fewer of them fit.
        assert_eq!(
            build_bank(&arch, &maps, &entries[..policies])
                .unwrap()
                .len(),
            policies
        );
    }
}
