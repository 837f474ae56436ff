//! A policy bank survives the blob format: built from masked networks, encoded, written to disk,
//! read back and decoded, it computes the same actions bit for bit and still balances CartPole.

use csp_core::arch::{Arch, ArchKind};
use csp_core::bank::{ActionMap, Context, PolicyBank};
use csp_core::dense::{NetworkParams, evaluate};
use csp_core::plants::cartpole::{self, CartPoleParams};

type Bank = PolicyBank<16, 512>;

/// A CartPole-shaped network tanh(c1*theta + c2*theta_dot + b) inside the full arch-0 layout.
fn cartpole_net(arch: &Arch, c1: f32, c2: f32, b: f32) -> (Vec<f32>, Vec<bool>, Vec<f32>) {
    let (mut w, mut m, mut bias) = (
        vec![0.0f32; arch.num_weights()],
        vec![false; arch.num_weights()],
        vec![0.0f32; arch.num_biases()],
    );
    let out = arch.weight_offset(6);
    for (input, c) in [(2usize, c1), (3, c2)] {
        w[out + input] = c;
        m[out + input] = true;
    }
    bias[38] = b;
    (w, m, bias)
}

#[test]
fn bank_round_trips_through_a_file_and_balances_cartpole() {
    let arch = Arch::new(ArchKind::Arranged0, 4).unwrap();
    let contexts = [(1u32, 10.0f32, 0.5f32), (2, 6.0, 0.3), (3, 14.0, 0.7)];
    let mut bank = Bank::new(arch, 1).unwrap();
    let mut nets = Vec::new();
    for &(id, force, length) in &contexts {
        // Stronger gains for weaker force, as the paper's Figure 5 shows.
        let net = cartpole_net(&arch, 40.0 / force, 8.0 / force, 0.0);
        let mut values = heapless::Vec::new();
        values.push(force).unwrap();
        values.push(length).unwrap();
        let params = NetworkParams {
            weights: &net.0,
            mask: &net.1,
            biases: &net.2,
        };
        bank.push_compiled(&arch, Context { id, values }, &[params], &[ActionMap::UNIT])
            .unwrap();
        nets.push(net);
    }
    let mut bytes = vec![0u8; bank.encoded_len_bound()];
    let len = bank.encode(&mut bytes).unwrap();
    bytes.truncate(len);
    let path = std::env::temp_dir().join(format!("csp-bank-{}.bin", std::process::id()));
    std::fs::write(&path, &bytes).unwrap();
    let read = std::fs::read(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    let decoded = Bank::decode(&read).unwrap();
    assert_eq!(decoded.len(), contexts.len());

    for (k, &(id, force, length)) in contexts.iter().enumerate() {
        let policy = decoded.select(id).unwrap();
        assert_eq!(policy.context().values.as_slice(), &[force, length]);
        let net = &nets[k];
        let params = NetworkParams {
            weights: &net.0,
            mask: &net.1,
            biases: &net.2,
        };
        let plant = CartPoleParams::with_task(force as f64, length as f64);
        let mut state = [0.02, -0.01, 0.04, 0.03];
        for step in 0..200 {
            let obs = cartpole::observe(&state);
            let mut action = [0.0f32];
            policy.act(&obs, &mut action).unwrap();
            // The decoded, compiled policy equals the masked dense network it came from.
            let dense = evaluate(&arch, &params, &obs).unwrap();
            assert_eq!(action[0].to_bits(), libm::tanhf(dense).to_bits());
            state = cartpole::step(&plant, &state, action[0] as f64);
            assert!(
                !cartpole::is_terminal(&state),
                "context {id} fell at step {step}"
            );
        }
    }
}
