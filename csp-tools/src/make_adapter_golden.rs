//! `make-adapter-golden`: the host's side of the firmware's adaptation test
//! (`csp-embedded/tests/adapt_on_target.rs`).
//!
//! ```text
//! cargo run -p csp-tools --bin make-adapter-golden -- ADAPTER.bin --force F --length L \
//!     [--transitions N] [--out FILE.golden.rs]
//! ```
//!
//! It plays the device's scenario with csp-core on the host: the prior policy (z at the prior
//! mean) on csp-core's CartPole plant with the task's force and pole length logs N transitions
//! ([`collect`]), the adapter adapts on them, and the adapted policy balances for 200 steps from
//! the app's start. The golden file holds the task, N, z, the prior and the adapted banks as blob
//! bytes and the closed loop's length and hash; the firmware plays the same scenario and compares
//! bit for bit. Beside it, `FILE.transitions.json` holds the transitions, so that a host test can
//! check that `csp adapt` makes the same bank from them.

use csp_core::adapt::{Keep, Posterior, Transition, Workspace, adapt_into};
use csp_core::adapter::Adapter;
use csp_core::bank::{Context, PolicyBank, PolicyRef};
use csp_core::blob::ServingBank;
use csp_core::plants::cartpole::{CartPoleParams, CartPoleState, is_terminal, observe, step};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Steps of the closed loop after adaptation (the `cartpole-fl-ood` horizon).
pub const STEPS: usize = 200;
/// Longest episode while logging transitions.
pub const EPISODE: usize = 200;

/// Where logging episode `k` starts: at rest, the pole 0.03 rad off upright, to the right on
/// even episodes and to the left on odd ones (so that a second episode is not a copy).
pub fn start(k: usize) -> CartPoleState {
    let theta = if k.is_multiple_of(2) { 0.03 } else { -0.03 };
    [0.0, 0.0, theta, 0.0]
}

/// Logs `n` transitions of `policy` on `params`: episodes from [`start`] `(0, 1, ...)`, each up
/// to [`EPISODE`] steps or its terminal step, reward 1 per step (CartPole's). Calls `visit`
/// with each; returns the episodes played.
pub fn collect<const P: usize, const N: usize>(
    policy: &PolicyRef<'_, P, N>,
    params: &CartPoleParams,
    n: usize,
    mut visit: impl FnMut(&Transition<'_>),
) -> usize {
    let mut done = 0;
    let mut episode = 0;
    while done < n {
        let mut s = start(episode);
        episode += 1;
        for _ in 0..EPISODE {
            if done == n {
                break;
            }
            let obs = observe(&s);
            let mut a = [0.0f32];
            if policy.act(&obs, &mut a).is_err() {
                break;
            }
            s = step(params, &s, f64::from(a[0]));
            let next = observe(&s);
            visit(&Transition {
                obs: &obs,
                action: &a,
                reward: 1.0,
                next_obs: &next,
            });
            done += 1;
            if is_terminal(&s) {
                break;
            }
        }
    }
    episode
}

/// FNV-1a over 64-bit words.
pub fn fnv(hash: u64, word: u64) -> u64 {
    let mut h = hash;
    for b in word.to_le_bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}

/// The FNV-1a offset basis.
pub const FNV_START: u64 = 0xCBF2_9CE4_8422_2325;

/// Runs `policy` from the app's start `[0, 0, 0.03, 0]` for up to [`STEPS`] steps: the steps
/// before the first terminal state and the hash of every state's bits (the terminal one
/// included).
pub fn closed_loop<const P: usize, const N: usize>(
    policy: &PolicyRef<'_, P, N>,
    params: &CartPoleParams,
) -> (usize, u64) {
    let mut s = start(0);
    let mut h = FNV_START;
    let mut a = [0.0f32];
    for t in 0..STEPS {
        if policy.act(&observe(&s), &mut a).is_err() {
            return (t, h);
        }
        s = step(params, &s, f64::from(a[0]));
        h = s.iter().fold(h, |h, v| fnv(h, v.to_bits()));
        if is_terminal(&s) {
            return (t, h);
        }
    }
    (STEPS, h)
}

/// The bank type of the scenario (the firmware uses the same capacities).
pub type ScenarioBank = PolicyBank<2, 256>;

/// What the scenario made.
pub struct Golden {
    /// The Rust source of the golden file.
    pub source: String,
    /// The transitions as the JSON `csp adapt --transitions` reads.
    pub transitions_json: String,
    /// Steps the adapted policy kept the pole up, and the prior's.
    pub steps_up: (usize, usize),
}

fn encode(bank: &ScenarioBank) -> Result<Vec<u8>, String> {
    let mut buf = vec![0u8; bank.encoded_len_bound()];
    let n = bank.encode(&mut buf).map_err(|e| e.to_string())?;
    buf.truncate(n);
    Ok(buf)
}

/// Plays the scenario and writes its golden file's text.
pub fn golden(adapter_bytes: &[u8], force: f32, length: f32, n: usize) -> Result<Golden, String> {
    let adapter = Adapter::decode(adapter_bytes).map_err(|e| e.to_string())?;
    if (adapter.n_obs(), adapter.n_actions()) != (4, 1) {
        return Err("not a CartPole adapter (4 observations, 1 action)".into());
    }
    let params = CartPoleParams::with_task(f64::from(force), f64::from(length));
    let mut serving = Box::new(ServingBank::<2, 256>::new());
    let mut ws = Box::new(Workspace::<1024, 64>::new());
    let ctx = |id| Context {
        id,
        values: heapless::Vec::from_slice(&[force, length]).expect("two values fit"),
    };
    let prior = Posterior::for_adapter(&adapter);
    serving
        .adapt(&adapter, &prior, 0, &mut ws, ctx(0), Keep::Nothing)
        .map_err(|e| format!("prior policy: {e}"))?;
    let prior_blob = encode(serving.bank())?;
    let prior_policy = serving.bank().policy(0).expect("one policy");
    let prior_up = closed_loop(&prior_policy, &params).0;
    let mut posterior = prior;
    let mut json = Vec::new();
    let mut refused = None;
    collect(&prior_policy, &params, n, |t| {
        if let Err(e) = adapter.observe(&mut posterior, t) {
            refused.get_or_insert(e);
        }
        json.push(format!(
            "{{\"obs\":{:?},\"action\":{:?},\"reward\":{:?},\"next_obs\":{:?}}}",
            t.obs, t.action, t.reward, t.next_obs
        ));
    });
    if let Some(e) = refused {
        return Err(format!("a transition was refused: {e}"));
    }
    let mut adapted = Box::new(ScenarioBank::new(*adapter.arch(), 1).map_err(|e| e.to_string())?);
    adapt_into(
        &adapter,
        &posterior,
        n as u32,
        &mut ws,
        &mut adapted,
        ctx(1),
    )
    .map_err(|e| format!("adaptation: {e}"))?;
    let blob = encode(&adapted)?;
    let policy = adapted.policy(0).expect("one policy");
    let (up, hash) = closed_loop(&policy, &params);
    let bytes = |b: &[u8]| {
        let mut s = String::new();
        for (i, x) in b.iter().enumerate() {
            if i % 20 == 0 {
                s.push_str("\n    ");
            }
            let _ = write!(s, "{x}, ");
        }
        s
    };
    let words = |v: &[f32]| {
        v.iter()
            .map(|x| format!("{:#010x}", x.to_bits()))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut source = String::new();
    let _ = writeln!(
        source,
        "// Generated by `make-adapter-golden` (csp-tools): the host's adaptation scenario on\n\
         // csp-core. Do not edit; remake it with the command in csp-embedded/README.md.\n"
    );
    let _ = writeln!(source, "/// Force magnitude of the task (its f32 bits).");
    let _ = writeln!(
        source,
        "pub const FORCE_BITS: u32 = {:#010x};",
        force.to_bits()
    );
    let _ = writeln!(source, "/// Pole half-length of the task (its f32 bits).");
    let _ = writeln!(
        source,
        "pub const LENGTH_BITS: u32 = {:#010x};",
        length.to_bits()
    );
    let _ = writeln!(
        source,
        "/// Transitions the prior policy logs before adapting."
    );
    let _ = writeln!(source, "pub const TRANSITIONS: usize = {n};");
    let _ = writeln!(source, "/// z, the posterior mean after them (f32 bits).");
    let mut z = [0.0f32; 16];
    let l = posterior.latent_dim();
    posterior.mean(&mut z[..l]);
    let _ = writeln!(source, "pub const Z_BITS: &[u32] = &[{}];", words(&z[..l]));
    let _ = writeln!(
        source,
        "/// The prior policy's bank (context 0), as blob bytes."
    );
    let _ = writeln!(
        source,
        "pub const PRIOR_BLOB: &[u8] = &[{}\n];",
        bytes(&prior_blob)
    );
    let _ = writeln!(
        source,
        "/// The adapted policy's bank (context 1), as blob bytes."
    );
    let _ = writeln!(
        source,
        "pub const ADAPTED_BLOB: &[u8] = &[{}\n];",
        bytes(&blob)
    );
    let _ = writeln!(
        source,
        "/// Steps the adapted policy keeps the pole up from [0, 0, 0.03, 0] (of {STEPS})."
    );
    let _ = writeln!(source, "pub const STEPS_UP: usize = {up};");
    let _ = writeln!(
        source,
        "/// FNV-1a of the bits of every state of that closed loop."
    );
    let _ = writeln!(source, "pub const TRAJECTORY_HASH: u64 = {hash:#018x};");
    let _ = writeln!(
        source,
        "/// Steps the prior policy keeps the pole up from there."
    );
    let _ = writeln!(source, "pub const PRIOR_STEPS_UP: usize = {prior_up};");
    Ok(Golden {
        source,
        transitions_json: format!("[\n{}\n]\n", json.join(",\n")),
        steps_up: (up, prior_up),
    })
}

const USAGE: &str = "usage: make-adapter-golden ADAPTER.bin --force F --length L \
                     [--transitions N] [--out FILE.golden.rs]";

/// The command line.
pub fn main() -> ExitCode {
    let mut args = std::env::args().skip(1);
    let (mut adapter, mut force, mut length) = (None::<PathBuf>, None::<f32>, None::<f32>);
    let (mut n, mut out) = (200usize, None::<PathBuf>);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{a} needs a value"));
        let r: Result<(), String> = (|| {
            match a.as_str() {
                "--force" => force = Some(value()?.parse().map_err(|e| format!("--force: {e}"))?),
                "--length" => {
                    length = Some(value()?.parse().map_err(|e| format!("--length: {e}"))?)
                }
                "--transitions" => {
                    n = value()?
                        .parse()
                        .map_err(|e| format!("--transitions: {e}"))?
                }
                "--out" => out = Some(PathBuf::from(value()?)),
                s if !s.starts_with('-') && adapter.is_none() => adapter = Some(PathBuf::from(s)),
                s => return Err(format!("unknown argument `{s}`")),
            }
            Ok(())
        })();
        if let Err(e) = r {
            eprintln!("error: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    }
    let (Some(adapter), Some(force), Some(length)) = (adapter, force, length) else {
        eprintln!("{USAGE}");
        return ExitCode::from(2);
    };
    let out = out.unwrap_or_else(|| adapter.with_extension("golden.rs"));
    match run(&adapter, force, length, n, &out) {
        Ok(g) => {
            println!(
                "wrote {} and {}: adapted on {n} transitions, the pole stays up {} of {STEPS} steps (the prior policy: {})",
                out.display(),
                transitions_path(&out).display(),
                g.steps_up.0,
                g.steps_up.1
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Where the transitions go beside a golden file: `NAME.golden.rs` -> `NAME.transitions.json`.
pub fn transitions_path(golden: &Path) -> PathBuf {
    let name = golden
        .file_name()
        .map(|n| n.to_string_lossy().replace(".golden.rs", ""))
        .unwrap_or_default();
    golden.with_file_name(format!("{name}.transitions.json"))
}

fn run(adapter: &Path, force: f32, length: f32, n: usize, out: &Path) -> Result<Golden, String> {
    let bytes = std::fs::read(adapter).map_err(|e| format!("{}: {e}", adapter.display()))?;
    let g = golden(&bytes, force, length, n)?;
    std::fs::write(out, &g.source).map_err(|e| format!("{}: {e}", out.display()))?;
    let t = transitions_path(out);
    std::fs::write(&t, &g.transitions_json).map_err(|e| format!("{}: {e}", t.display()))?;
    Ok(g)
}
