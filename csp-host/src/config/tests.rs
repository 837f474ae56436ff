use super::*;

#[test]
fn all_presets_parse() {
    for (env, name, text) in PRESETS {
        TrainConfig::from_toml(text).unwrap_or_else(|e| panic!("{env}/{name}: {e}"));
    }
}

#[test]
fn defaults_are_the_authors_values() {
    let c = TrainConfig::resolve("cartpole-fl-ood", "paper", &[]).unwrap();
    assert_eq!(
        c,
        TrainConfig::default(),
        "CartPole's paper preset is the defaults"
    );
    assert_eq!(c.schedule.num_iterations, 500);
    assert_eq!(c.schedule.num_train_steps_per_itr, 4000);
    assert_eq!(c.schedule.meta_batch, 10);
    assert_eq!(c.schedule.batch_size, 256);
    assert_eq!(c.encoder.embedding_batch_size, 100);
    assert_eq!(c.sac.q_hidden, vec![300, 300, 300]);
    assert_eq!(c.encoder.hidden, vec![200, 200, 200]);
    assert_eq!(
        (c.sac.reward_scale, c.sac.alpha, c.encoder.kl_lambda),
        (5.0, 0.2, 0.1)
    );
    assert_eq!(
        (c.csp.final_temp, c.csp.spls, c.csp.hard_epoch),
        (0.03, 0.25, 25)
    );
}

#[test]
fn every_env_has_every_preset() {
    for spec in crate::envs::env_specs() {
        for name in ["paper", "quick", "standard"] {
            let c = TrainConfig::resolve(spec.id, name, &[])
                .unwrap_or_else(|e| panic!("{}/{name}: {e}", spec.id));
            assert_eq!(
                c.collect.max_path_length, spec.max_path_length,
                "{}/{name}",
                spec.id
            );
        }
    }
}

/// The per-env rows of the authors' configs (docs/design.md section 6).
#[test]
fn paper_presets_follow_the_authors_table() {
    // env, iterations, initial steps, prior, extra posterior, train steps, path length,
    // evals, steps per eval, meta-batch, next obs in context
    #[rustfmt::skip]
    let rows = [
        ("cartpole-fl-ood", 500, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
        ("lunarlander-g", 500, 4000, 2000, 3000, 8000, 1000, 2, 3000, 10, true),
        ("inverted-double-pendulum-params", 500, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
        ("hopper-params", 500, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
        ("walker2d-params", 700, 2000, 400, 600, 4000, 200, 2, 600, 10, true),
        ("cheetah-vel-ood", 500, 2000, 400, 600, 2000, 200, 1, 600, 16, false),
    ];
    for (env, its, init, prior, extra, train, path, evals, per_eval, mb, next) in rows {
        let c = TrainConfig::resolve(env, "paper", &[]).unwrap();
        let got = (
            c.schedule.num_iterations,
            c.collect.num_initial_steps,
            c.collect.num_steps_prior,
            c.collect.num_extra_rl_steps_posterior,
            c.schedule.num_train_steps_per_itr,
            c.collect.max_path_length,
            c.eval.num_evals,
            c.eval.num_steps_per_eval,
            c.schedule.meta_batch,
            c.encoder.use_next_obs_in_context,
        );
        let want = (
            its, init, prior, extra, train, path, evals, per_eval, mb, next,
        );
        assert_eq!(got, want, "{env}");
        assert_eq!(
            (c.sac.reward_scale, c.schedule.batch_size),
            (5.0, 256),
            "{env}"
        );
    }
}

/// A preset names only what differs from the defaults: every value it sets is not the default.
#[test]
fn presets_are_sparse() {
    let defaults = to_table(&TrainConfig::default());
    for (env, name, text) in PRESETS {
        let t: toml::Table = toml::from_str(text).unwrap();
        for (section, keys) in &t {
            for (key, v) in keys.as_table().unwrap() {
                let d = &defaults[section][key.as_str()];
                assert_ne!(v, d, "{env}/{name}: {section}.{key} restates the default");
            }
        }
    }
}

#[test]
fn overrides_apply_and_errors_name_the_key() {
    let c = TrainConfig::resolve(
        "cartpole-fl-ood",
        "quick",
        &[
            "schedule.meta_batch=3".into(),
            "sac.q_hidden=16,16".into(),
            "sac.alpha=0.1".into(),
            "csp.arch=arch1".into(),
            "csp.selector=l1".into(),
        ],
    )
    .unwrap();
    assert_eq!(c.schedule.meta_batch, 3);
    assert_eq!(c.sac.q_hidden, vec![16, 16]);
    assert_eq!(c.sac.alpha, 0.1);
    assert_eq!(c.csp.arch, csp_core::ArchKind::Arranged1);
    assert_eq!(c.csp.selector, crate::policies::csp::Selector::L1);
    let err = |set: &str| {
        TrainConfig::resolve("cartpole-fl-ood", "quick", &[set.into()])
            .unwrap_err()
            .to_string()
    };
    let e = err("schedule.metabatch=3");
    assert!(
        e.contains("schedule.metabatch") && e.contains("schedule.meta_batch"),
        "{e}"
    );
    let e = err("meta_batch=3");
    assert!(e.contains("did you mean `schedule.meta_batch`"), "{e}");
    let e = err("sac.discount=1.5");
    assert!(e.contains("sac.discount") && e.contains("[0, 1]"), "{e}");
    let e = err("schedule.meta_batch=x");
    assert!(
        e.contains("schedule.meta_batch") && e.contains("integer"),
        "{e}"
    );
    let e = err("csp.arch=arch9");
    assert!(
        e.contains("csp.arch") && e.contains("arch9") && e.contains("arch1"),
        "{e}"
    );
    let e = err("csp.selector=mask");
    assert!(e.contains("csp.selector") && e.contains("path"), "{e}");
    let e = TrainConfig::resolve("cartpole-fl-ood", "fast", &[])
        .unwrap_err()
        .to_string();
    assert!(e.contains("paper, quick"), "{e}");
}

#[test]
fn run_config_round_trips_and_the_flat_format_migrates() {
    let cfg = RunConfig {
        env: "cartpole-fl-ood".into(),
        policy: PolicyKind::Csp,
        preset: "quick".into(),
        seed: 7,
        threads: 2,
        overrides: vec!["csp.spls=0.1".into()],
        train: TrainConfig::resolve("cartpole-fl-ood", "quick", &["csp.spls=0.1".into()]).unwrap(),
    };
    assert_eq!(RunConfig::from_toml(&cfg.to_toml()).unwrap(), cfg);
    // The flat layout of earlier run folders: every key under [train].
    let mut flat = String::from(
        "env = \"cartpole-fl-ood\"\npolicy = \"csp\"\npreset = \"quick\"\nseed = 7\n\
         overrides = [\"csp_spls=0.1\"]\n\n[train]\n",
    );
    let sections = to_table(&cfg.train);
    for (old, new) in FLAT_KEYS {
        let (s, k) = new.split_once('.').unwrap();
        flat.push_str(&format!("{old} = {}\n", sections[s][k]));
    }
    let migrated = RunConfig::from_toml(&flat).unwrap();
    assert_eq!(migrated.train, cfg.train);
    assert_eq!(
        migrated.threads, 1,
        "runs from before the setting ran on one thread"
    );
    assert_eq!(migrated.overrides, vec!["csp_spls=0.1".to_string()]);
    let e = RunConfig::from_toml(&flat.replace("meta_batch", "metabatch"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("train.metabatch"), "{e}");
    for bad in ["threads = 0", "threads = 257"] {
        let text = cfg.to_toml().replace("threads = 2", bad);
        let e = RunConfig::from_toml(&text).unwrap_err().to_string();
        assert!(e.contains("threads") && e.contains("1..=256"), "{bad}: {e}");
    }
}

#[test]
fn every_flat_key_maps_to_a_key() {
    let keys = TrainConfig::keys();
    for (old, new) in FLAT_KEYS {
        assert!(keys.iter().any(|k| k == new), "{old} -> {new}");
    }
    assert_eq!(keys.len(), FLAT_KEYS.len(), "every key has a flat name");
}

#[test]
fn flat_values_list_every_key_with_its_value_as_written() {
    let cfg = TrainConfig::resolve(
        "hopper-params",
        "standard",
        &["csp.spls=0.05".into(), "sac.q_hidden=32,32".into()],
    )
    .unwrap();
    let values = cfg.flat_values();
    let keys: Vec<&str> = values.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys, TrainConfig::keys());
    let get = |key: &str| &values.iter().find(|(k, _)| k == key).unwrap().1;
    assert_eq!(get("csp.spls"), "0.05");
    assert_eq!(get("sac.reward_scale"), "5.0");
    assert_eq!(get("sac.q_hidden"), "[32, 32]");
    assert_eq!(get("schedule.num_iterations"), "80");
    assert_eq!(get("encoder.context_free"), "false");
}
