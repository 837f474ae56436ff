//! Unit tests of the MuJoCo envs (run with `cargo test -p csp-host --features mujoco --lib
//! envs::mujoco`); `tests/mujoco_parity.rs` compares them with Gymnasium.

use super::*;
use crate::envs::{input_names, make_env};
use serde_json::json;

const PARAM_KINDS: [Kind; 3] = [Kind::InvertedDoublePendulum, Kind::Hopper, Kind::Walker2d];

fn assert_send<T: Send>() {}

#[test]
fn envs_are_send() {
    assert_send::<MujocoEnv>();
}

#[test]
fn param_tables_match_the_model_files() {
    for kind in PARAM_KINDS {
        let m = kind.load_model();
        let f = m.ffi();
        let (nbody, nv, njnt, ngeom) = (f.nbody as usize, f.nv as usize, f.njnt as usize, f.ngeom);
        let ngeom = ngeom as usize;
        assert_eq!(njnt, nv, "{kind:?}: one dof per joint");
        let params = kind.spec().params;
        assert_eq!(
            params.len(),
            4 * (nbody - 1) + nv + 3 * ngeom,
            "{kind:?}: one parameter per element of body_mass and body_inertia (world body left \
             out), dof_damping and geom_friction"
        );
        let mut targets: Vec<Target> = params
            .iter()
            .map(|p| resolve(&m, p.name).unwrap_or_else(|| panic!("{kind:?}: {}", p.name)))
            .collect();
        // In array order, as written out.
        let expected: Vec<Target> = (1..nbody)
            .map(Target::Mass)
            .chain((1..nbody).flat_map(|b| (0..3).map(move |c| Target::Inertia(b, c))))
            .chain((0..nv).map(Target::Damping))
            .chain((0..ngeom).flat_map(|g| (0..3).map(move |c| Target::Friction(g, c))))
            .collect();
        assert_eq!(targets, expected, "{kind:?}");
        targets.dedup();
        assert_eq!(targets.len(), params.len());
        for p in params {
            let base = if p.name.starts_with("dof_damping.") {
                "1.3^k"
            } else {
                "1.5^k"
            };
            assert!(
                p.doc.starts_with(&format!("exponent k: multiplier {base}")),
                "{}: {}",
                p.name,
                p.doc
            );
            assert_eq!(
                (p.default, p.train, p.test),
                (0.0, &[(-3.0, 3.0)][..], &[(-3.0, 3.0)][..])
            );
            assert!(!p.positive);
        }
        // Every dof is named after its joint.
        for (i, p) in params
            .iter()
            .filter(|p| p.name.starts_with("dof_damping."))
            .enumerate()
        {
            let joint = m.id_to_name(MjtObjBase::mjOBJ_JOINT, i).unwrap();
            assert_eq!(p.name, format!("dof_damping.{joint}"));
        }
    }
    assert_eq!(params::INVERTED_DOUBLE_PENDULUM.len(), 30);
    assert_eq!(params::HOPPER.len(), 37);
    assert_eq!(params::WALKER2D.len(), 61);
}

#[test]
fn sizes_match_the_models() {
    let expected_dt = [0.05, 0.008, 0.008, 0.05];
    for (kind, dt) in Kind::ALL.into_iter().zip(expected_dt) {
        let spec = kind.spec();
        let env = MujocoEnv::new(kind, 0);
        let f = env.model().ffi();
        let (nq, nv, nu) = (f.nq as usize, f.nv as usize, f.nu as usize);
        assert_eq!(spec.action_dim, nu, "{kind:?}");
        let obs_dim = match kind {
            Kind::InvertedDoublePendulum => 1 + 2 * (nq - 1) + nv + 1,
            _ => nq - 1 + nv,
        };
        assert_eq!(spec.obs_dim, obs_dim, "{kind:?}");
        assert_eq!(input_names(spec.id).len(), spec.obs_dim, "{kind:?}");
        for r in env.model().actuator_ctrlrange() {
            assert_eq!(*r, [-1.0, 1.0], "{kind:?}: symmetric ctrlrange");
        }
        assert!((env.dt() - dt).abs() < 1e-15, "{kind:?}: {}", env.dt());
        let mut env = make_env(spec.id, 0).unwrap();
        let obs = env.reset(1);
        assert_eq!(obs.len(), spec.obs_dim);
        assert!(obs.iter().all(|x| x.is_finite()));
    }
}

#[test]
fn tasks_are_a_pure_function_of_the_seed() {
    for kind in Kind::ALL {
        assert_eq!(sample_tasks(kind, 3), sample_tasks(kind, 3));
        assert_ne!(sample_tasks(kind, 3), sample_tasks(kind, 4));
        assert_eq!(MujocoEnv::new(kind, 3).tasks(), &sample_tasks(kind, 3)[..]);
    }
    let tasks = sample_tasks(Kind::HalfCheetah, 7);
    assert_eq!(tasks.len(), 65);
    for (i, t) in tasks.iter().enumerate() {
        let v = t.get("goal_velocity").unwrap();
        let range = if i < 50 { 0.0..2.5 } else { 2.5..3.0 };
        assert!(range.contains(&v), "{t}");
    }
    for t in sample_tasks(Kind::Walker2d, 7) {
        assert_eq!(t.params.len(), 61);
        assert!(t.params.iter().all(|(_, k)| (-3.0..3.0).contains(k)), "{t}");
    }
}

#[test]
fn tasks_multiply_the_model_files_values() {
    let mut env = MujocoEnv::new(Kind::Hopper, 0);
    let spec = kind_spec(Kind::Hopper);
    let task = spec
        .task_from_json(&json!({
            "body_mass.thigh": 1.0,
            "body_inertia.foot.y": -2.0,
            "dof_damping.leg_joint": 3.0,
            "geom_friction.floor.spin": 0.5,
        }))
        .unwrap();
    env.set_task_params(&task).unwrap();
    let (b, m) = (env.base_model(), env.model());
    let thigh = m.name_to_id(MjtObjBase::mjOBJ_BODY, "thigh").unwrap();
    let foot = m.name_to_id(MjtObjBase::mjOBJ_BODY, "foot").unwrap();
    let leg = m.name_to_id(MjtObjBase::mjOBJ_JOINT, "leg_joint").unwrap();
    let floor = m.name_to_id(MjtObjBase::mjOBJ_GEOM, "floor").unwrap();
    assert_eq!(m.body_mass()[thigh], b.body_mass()[thigh] * 1.5);
    assert_eq!(
        m.body_inertia()[foot][1],
        b.body_inertia()[foot][1] * 1.5f64.powf(-2.0)
    );
    assert_eq!(m.body_inertia()[foot][0], b.body_inertia()[foot][0]);
    assert_eq!(
        m.dof_damping()[leg],
        b.dof_damping()[leg] * 1.3f64.powf(3.0)
    );
    assert_eq!(
        m.geom_friction()[floor][1],
        b.geom_friction()[floor][1] * 1.5f64.powf(0.5)
    );
    assert_eq!(m.geom_friction()[floor][0], b.geom_friction()[floor][0]);
    // The default task is the model file's model.
    env.set_task_params(&spec.task_from_json(&json!({})).unwrap())
        .unwrap();
    assert_eq!(env.model().body_mass(), env.base_model().body_mass());
    assert_eq!(
        env.model().geom_friction(),
        env.base_model().geom_friction()
    );
}

fn kind_spec(kind: Kind) -> &'static EnvSpec {
    kind.spec()
}

#[test]
fn reset_is_deterministic_and_noise_is_v5s() {
    for kind in Kind::ALL {
        let mut env = MujocoEnv::new(kind, 0);
        assert_eq!(env.reset(9), env.reset(9));
        let init_qpos = env.init_qpos.clone();
        let mut max_dev: f64 = 0.0;
        for seed in 0..50 {
            env.reset(seed);
            for (q, q0) in env.qpos().iter().zip(&init_qpos) {
                max_dev = max_dev.max((q - q0).abs());
            }
            if matches!(kind, Kind::Hopper | Kind::Walker2d) {
                assert!(env.qvel().iter().all(|v| v.abs() < 5e-3), "{kind:?}");
            }
        }
        let s = kind.reset_noise_scale();
        assert!(max_dev < s && max_dev > 0.5 * s, "{kind:?}: {max_dev}");
    }
}

#[test]
fn state_round_trips_exactly() {
    let mut env = MujocoEnv::new(Kind::HalfCheetah, 0);
    env.reset(3);
    let qpos = env.qpos().to_vec();
    let qvel = env.qvel().to_vec();
    let text = serde_json::to_string(&json!({"qpos": qpos, "qvel": qvel})).unwrap();
    let a = env.step(&[0.1, -0.2, 0.3, 0.0, 1.0, -1.0]).unwrap();
    env.reset_to_state(&serde_json::from_str(&text).unwrap())
        .unwrap();
    assert_eq!(env.qpos(), &qpos[..]);
    assert_eq!(env.qvel(), &qvel[..]);
    let b = env.step(&[0.1, -0.2, 0.3, 0.0, 1.0, -1.0]).unwrap();
    assert_eq!(a, b);
}

#[test]
fn rewards_flags_and_truncation() {
    // HalfCheetah at rest with zero actions: the reward is -|v_x - goal|, never terminated.
    let mut env = MujocoEnv::new(Kind::HalfCheetah, 0);
    let spec = kind_spec(Kind::HalfCheetah);
    env.set_task_params(&spec.task_from_json(&json!({"goal_velocity": 2.0})).unwrap())
        .unwrap();
    env.reset(0);
    for t in 1..=MAX_PATH_LENGTH + 1 {
        let x0 = env.qpos()[0];
        let s = env.step(&[0.5; 6]).unwrap();
        let v = (env.qpos()[0] - x0) / env.dt();
        let cost = f64::from(0.05f32 * (6.0 * 0.25f32));
        assert_eq!(s.reward, -(v - 2.0).abs() - cost);
        assert!(!s.terminated);
        assert_eq!(s.truncated, t >= MAX_PATH_LENGTH);
    }
    // Hopper with no control falls over; the terminating step pays no healthy bonus.
    let mut env = MujocoEnv::new(Kind::Hopper, 0);
    env.reset(0);
    let mut terminated_at = None;
    for t in 0..MAX_PATH_LENGTH {
        let x0 = env.qpos()[0];
        let s = env.step(&[0.0; 3]).unwrap();
        let v = (env.qpos()[0] - x0) / env.dt();
        if s.terminated {
            assert_eq!(s.reward, v);
            terminated_at = Some(t);
            break;
        }
        assert_eq!(s.reward, v + 1.0);
    }
    assert!(
        terminated_at.is_some(),
        "the uncontrolled hopper never fell"
    );
    // The double pendulum falls too: 10 - penalties while upright, no bonus once it is down.
    let mut env = MujocoEnv::new(Kind::InvertedDoublePendulum, 0);
    env.reset(0);
    let mut fell = false;
    for _ in 0..MAX_PATH_LENGTH {
        let s = env.step(&[1.0]).unwrap();
        assert!(s.reward <= if s.terminated { 0.0 } else { 10.0 });
        if s.terminated {
            fell = true;
            break;
        }
    }
    assert!(fell);
}

#[test]
fn errors() {
    for kind in Kind::ALL {
        let mut env = MujocoEnv::new(kind, 0);
        let a = vec![0.0; kind.spec().action_dim];
        assert!(matches!(env.step(&a), Err(EnvError::NotReset)));
        env.reset(0);
        let mut bad = a.clone();
        bad[0] = f32::NAN;
        assert!(matches!(
            env.step(&bad),
            Err(EnvError::NonFiniteAction { index: 0, .. })
        ));
        assert!(matches!(
            env.step(&[0.0; 7]),
            Err(EnvError::ActionDim { got: 7, .. })
        ));
        env.step(&a).unwrap();
        // A task switch needs a reset.
        env.set_task(1).unwrap();
        assert!(matches!(env.step(&a), Err(EnvError::NotReset)));
        let (nq, nv) = (env.init_qpos.len(), env.init_qvel.len());
        let ok = json!({"qpos": vec![0.0; nq], "qvel": vec![0.0; nv]});
        env.reset_to_state(&ok).unwrap();
        for (bad, needle) in [
            (json!([0.0, 1.0]), "JSON object"),
            (
                json!({"qpos": vec![0.0; nq + 1], "qvel": vec![0.0; nv]}),
                "`qpos` has",
            ),
            (json!({"qpos": vec![0.0; nq]}), "`qvel` must be"),
            (
                json!({"qpos": vec![0.0; nq], "qvel": vec![0.0; nv], "act": []}),
                "unknown key",
            ),
            (
                json!({"qpos": vec![0.0; nq], "qvel": vec!["x"; nv]}),
                "`qvel` value 0",
            ),
            (
                json!({"qpos": vec![f64::INFINITY; nq], "qvel": vec![0.0; nv]}),
                "`qpos` value 0",
            ),
        ] {
            let e = env.reset_to_state(&bad).unwrap_err().to_string();
            assert!(e.contains(needle), "{kind:?} {bad}: {e}");
        }
        let mut qpos = vec![json!(0.0); nq];
        qpos[nq - 1] = json!("nan");
        let e = env
            .reset_to_state(&json!({"qpos": qpos, "qvel": vec![0.0; nv]}))
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("`qpos` value {}", nq - 1)), "{e}");
        let e = env
            .set_task_params(&Task {
                id: 0,
                params: vec![("nope".into(), 1.0)],
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown parameter"), "{e}");
        if kind != Kind::HalfCheetah {
            let name = kind.spec().params[0].name;
            for k in [1e4, -1e4] {
                let task = kind.spec().task_from_json(&json!({ name: k })).unwrap();
                let e = env.set_task_params(&task).unwrap_err().to_string();
                assert!(e.contains("not a finite positive number"), "{e}");
            }
        }
    }
}

#[test]
fn control_cost_is_numpys_float32() {
    assert_eq!(control_cost_f32(1e-3, &[0.0; 3]), 0.0);
    let a = [0.3f32, -0.7, 0.11];
    let ctrl: Vec<f64> = a.iter().map(|&x| f64::from(x)).collect();
    let s = a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
    assert_eq!(control_cost_f32(1e-3, &ctrl), f64::from(1e-3f32 * s));
}

/// Env steps per second, for the record (run in release:
/// `cargo test --release -p csp-host --features mujoco --lib steps_per_second -- --ignored
/// --nocapture`). Random actions, a reset with a fresh seed whenever an episode ends.
#[test]
#[ignore = "timing; run in release"]
fn steps_per_second() {
    for kind in Kind::ALL {
        let mut env = MujocoEnv::new(kind, 0);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let dim = kind.spec().action_dim;
        let mut seed = 0;
        env.reset(seed);
        let n = 20_000;
        let start = std::time::Instant::now();
        for _ in 0..n {
            let a: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let s = env.step(&a).unwrap();
            if s.terminated || s.truncated {
                seed += 1;
                env.reset(seed);
            }
        }
        let secs = start.elapsed().as_secs_f64();
        println!(
            "{}: {:.0} env steps/s ({} MuJoCo steps each)",
            kind.spec().id,
            n as f64 / secs,
            kind.frame_skip()
        );
    }
}
