//! The property the adapter fuzzer checks, shared by the libFuzzer target
//! (`fuzz/fuzz_targets/adapter.rs`) and the regression test over its findings
//! (`tests/adapter.rs`), so both check the same thing.
//!
//! For any bytes: decoding never panics; whatever decodes takes ordinary and hostile transitions
//! (each accepted or refused with a documented error, a refused one leaving the posterior as it
//! was), generates a policy twice with the same bits, and pushes it into a bank or a serving
//! bank, which on error keeps serving what it served.

use csp_core::adapt::{AdaptError, Keep, Posterior, Transition, Workspace};
use csp_core::adapter::{
    ADAPTER_FRAME_LEN, ADAPTER_MAGIC, ADAPTER_VERSION, Adapter, AdapterSpec, LayerParams,
    MemberParams, WeightFormat, encode, encoded_len,
};
use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::blob::{ServingBank, crc32};

/// Room for any adapter's generated policy (8 action dimensions of arch 1 at 32 inputs).
pub type FuzzWorkspace = Workspace<{ 8 * 1991 }, { 8 * 48 }>;
/// The bank adapted policies go into.
pub type FuzzBank = PolicyBank<4, 1024>;

/// Xorshift values in [-1, 1) from a seed (csp-core alone: the fuzz crate includes this file).
pub struct Values(u64);

impl Values {
    /// A stream seeded by `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed | 1)
    }

    /// The next value.
    pub fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    /// `n` values times `scale`.
    pub fn take(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| self.next() * scale).collect()
    }
}

/// A small random adapter: arch 0 on `n_obs` inputs, `n_actions` dimensions, latent 2, one
/// hidden layer of 4 (encoder) and 3 (generator), f32 weights.
pub fn tiny_adapter(seed: u64, n_obs: usize, n_actions: usize) -> Vec<u8> {
    tiny_adapter_in(seed, n_obs, n_actions, WeightFormat::F32)
}

/// [`tiny_adapter`] with weights stored in `format`.
pub fn tiny_adapter_in(seed: u64, n_obs: usize, n_actions: usize, format: WeightFormat) -> Vec<u8> {
    let arch = Arch::new(ArchKind::Arranged0, n_obs).unwrap();
    let maps = vec![ActionMap::UNIT; n_actions];
    let (enc_h, gen_h) = ([4usize], [3usize]);
    let spec = AdapterSpec {
        arch,
        n_actions,
        latent_dim: 2,
        use_next_obs: true,
        format,
        encoder_hidden: &enc_h,
        generator_hidden: &gen_h,
        maps: &maps,
    };
    let mut v = Values::new(seed);
    let c = 2 * n_obs + n_actions + 1;
    let mut layer = |i: usize, o: usize, scale: f32| (v.take(i * o, scale), v.take(o, scale));
    let enc = [layer(c, 4, 0.5), layer(4, 4, 0.5)];
    let (w, b) = (arch.num_weights(), arch.num_biases());
    let members: Vec<[(Vec<f32>, Vec<f32>); 6]> = (0..n_actions)
        .map(|_| {
            [
                layer(2, 3, 1.0),
                layer(3, w, 1.0),
                layer(2, 3, 1.0),
                layer(3, b, 0.1),
                layer(2, 3, 1.0),
                layer(3, w, 3.0),
            ]
        })
        .collect();
    fn lp((w, b): &(Vec<f32>, Vec<f32>)) -> LayerParams<'_> {
        LayerParams {
            weights: w,
            biases: b,
        }
    }
    let enc_l: Vec<LayerParams<'_>> = enc.iter().map(lp).collect();
    let mem_l: Vec<[LayerParams<'_>; 6]> = members.iter().map(|m| m.each_ref().map(lp)).collect();
    let mems: Vec<MemberParams<'_>> = mem_l
        .iter()
        .map(|m| MemberParams {
            constw: &m[0..2],
            constb: &m[2..4],
            score: &m[4..6],
        })
        .collect();
    let mut buf = vec![0u8; encoded_len(&spec).unwrap()];
    let n = encode(&spec, &enc_l, &mems, &mut buf).unwrap();
    assert_eq!(n, buf.len());
    buf
}

/// Frames `payload` as an adapter with a correct checksum.
pub fn framed(payload: &[u8]) -> Vec<u8> {
    let mut b = Vec::with_capacity(ADAPTER_FRAME_LEN + payload.len());
    b.extend_from_slice(&ADAPTER_MAGIC);
    b.extend_from_slice(&ADAPTER_VERSION.to_le_bytes());
    b.extend_from_slice(&[0, 0]);
    b.extend_from_slice(&(payload.len() as u32).to_le_bytes());
    b.extend_from_slice(&crc32(payload).to_le_bytes());
    b.extend_from_slice(payload);
    b
}

/// The property on whole adapter bytes.
pub fn check(data: &[u8]) {
    let Ok(adapter) = Adapter::decode(data) else {
        return;
    };
    let (n, a) = (adapter.n_obs(), adapter.n_actions());
    let mut v = Values::new(data.len() as u64 ^ 0xA5A5);
    let mut posterior = Posterior::for_adapter(&adapter);
    for k in 0..6 {
        let obs = v.take(n, 2.0);
        let mut action = v.take(a, 1.0);
        let next = v.take(n, 2.0);
        let mut reward = v.next();
        match k {
            3 => action[0] = 1.5,
            4 => reward = f32::NAN,
            _ => {}
        }
        let before = posterior;
        let t = Transition {
            obs: &obs,
            action: &action,
            reward,
            next_obs: &next,
        };
        match adapter.observe(&mut posterior, &t) {
            Ok(()) => assert_eq!(posterior.count(), before.count() + 1),
            Err(AdaptError::ActionOutOfRange | AdaptError::NonFinite) => {
                assert_eq!(posterior, before, "a refused transition changes nothing")
            }
            Err(e) => panic!("unexpected error {e:?}"),
        }
    }
    let short = [0.0f32; 1];
    let t = Transition {
        obs: &short,
        action: &short,
        reward: 0.0,
        next_obs: &short,
    };
    if n != 1 {
        assert_eq!(
            adapter.observe(&mut posterior, &t),
            Err(AdaptError::ObservationLength)
        );
    }
    let mut ws = Box::new(FuzzWorkspace::new());
    ws.generate_from(&adapter, &posterior).unwrap();
    let first: Vec<u32> = ws.weights().iter().map(|x| x.to_bits()).collect();
    let mask = ws.mask().to_vec();
    ws.generate_from(&adapter, &posterior).unwrap();
    let again: Vec<u32> = ws.weights().iter().map(|x| x.to_bits()).collect();
    assert_eq!(first, again, "generation is deterministic");
    assert_eq!(mask, ws.mask());
    let mut bank = FuzzBank::new(*adapter.arch(), a).unwrap();
    let ctx = Context {
        id: 1,
        values: Default::default(),
    };
    let pushed = ws.push_into(&adapter, &mut bank, ctx.clone());
    if pushed.is_ok() {
        let p = bank.select(1).unwrap();
        let mut out = vec![0.0f32; a];
        let obs = v.take(n, 1.0);
        if p.act(&obs, &mut out).is_ok() {
            assert!(out.iter().all(|x| x.is_finite()));
        }
    } else {
        assert!(bank.is_empty(), "a failed push leaves the bank as it was");
    }
    let mut serving = Box::new(ServingBank::<4, 1024>::new());
    let first = serving.adapt(&adapter, &posterior, 0, &mut ws, ctx.clone(), Keep::Nothing);
    let before = serving.bank().len();
    // Too few transitions: refused, and the serving bank (empty or the first policy) stays.
    let need = posterior.count() + 1;
    assert_eq!(
        serving.adapt(
            &adapter,
            &posterior,
            need,
            &mut ws,
            ctx.clone(),
            Keep::Serving
        ),
        Err(AdaptError::TooFewTransitions {
            have: posterior.count(),
            need
        })
    );
    assert_eq!(serving.bank().len(), before);
    if first.is_ok() {
        // The same context id again, keeping the serving bank: a duplicate, refused.
        assert!(
            serving
                .adapt(&adapter, &posterior, 0, &mut ws, ctx, Keep::Serving)
                .is_err()
        );
        assert_eq!(serving.bank().len(), 1);
    }
}

/// The property on a payload, framed with a correct checksum first.
pub fn check_payload(payload: &[u8]) {
    check(&framed(payload));
}
