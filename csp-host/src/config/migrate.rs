//! The flat format of earlier run folders (every key under `[train]`, named with prefixes such
//! as `csp_` and `hyper_`) and its translation to the sections.

use super::ConfigError;

/// The keys of the flat format (every key under `[train]`) and where each one lives now.
pub const FLAT_KEYS: &[(&str, &str)] = &[
    ("num_iterations", "schedule.num_iterations"),
    (
        "num_train_steps_per_itr",
        "schedule.num_train_steps_per_itr",
    ),
    ("meta_batch", "schedule.meta_batch"),
    ("batch_size", "schedule.batch_size"),
    ("replay_buffer_size", "schedule.replay_buffer_size"),
    ("checkpoint_every", "schedule.checkpoint_every"),
    ("num_initial_steps", "collect.num_initial_steps"),
    ("num_tasks_sample", "collect.num_tasks_sample"),
    ("num_steps_prior", "collect.num_steps_prior"),
    (
        "num_extra_rl_steps_posterior",
        "collect.num_extra_rl_steps_posterior",
    ),
    ("max_path_length", "collect.max_path_length"),
    ("num_evals", "eval.num_evals"),
    ("num_steps_per_eval", "eval.num_steps_per_eval"),
    ("num_exp_traj_eval", "eval.num_exp_traj_eval"),
    ("eval_train_tasks", "eval.train_tasks"),
    ("eval_every", "eval.every"),
    ("latent_dim", "encoder.latent_dim"),
    ("encoder_hidden", "encoder.hidden"),
    ("context_lr", "encoder.lr"),
    ("kl_lambda", "encoder.kl_lambda"),
    ("embedding_batch_size", "encoder.embedding_batch_size"),
    ("use_next_obs_in_context", "encoder.use_next_obs_in_context"),
    ("context_free", "encoder.context_free"),
    ("q_hidden", "sac.q_hidden"),
    ("discount", "sac.discount"),
    ("reward_scale", "sac.reward_scale"),
    ("alpha", "sac.alpha"),
    ("learn_alpha", "sac.learn_alpha"),
    ("target_entropy_per_action", "sac.target_entropy_per_action"),
    ("soft_target_tau", "sac.soft_target_tau"),
    ("policy_lr", "sac.policy_lr"),
    ("qf_lr", "sac.qf_lr"),
    ("policy_hidden", "pearl.hidden"),
    ("policy_mean_reg", "pearl.mean_reg"),
    ("policy_std_reg", "pearl.std_reg"),
    ("csp_arch", "csp.arch"),
    ("csp_hard_epoch", "csp.hard_epoch"),
    ("csp_final_temp", "csp.final_temp"),
    ("csp_target_ratio", "csp.target_ratio"),
    ("csp_spls", "csp.spls"),
    ("csp_constrain_scale", "csp.constrain_scale"),
    ("csp_logit_bound", "csp.logit_bound"),
    ("csp_penalty_scale", "csp.penalty_scale"),
    ("csp_l1_scale", "csp.l1_scale"),
    ("csp_grad_norm", "csp.grad_norm"),
    ("csp_sample_num", "csp.sample_num"),
    ("csp_straight_through", "csp.straight_through"),
    ("csp_selector", "csp.selector"),
    ("csp_l1_max_scale", "csp.l1_max_scale"),
    ("csp_context_hidden", "csp.context_hidden"),
    ("csp_std_hidden", "csp.std_hidden"),
    ("hyper_primary_hidden", "hyper.primary_hidden"),
    ("hyper_hidden", "hyper.hidden"),
    ("hyper_blocks", "hyper.blocks"),
];

/// Rewrites a `config.toml` table of the flat format (every key under `[train]`, string policy
/// names) into the sectioned one. Tables already in the sectioned format pass unchanged.
pub fn migrate_flat(mut table: toml::Table) -> Result<toml::Table, ConfigError> {
    let Some(toml::Value::Table(flat)) = table.remove("train") else {
        return Ok(table);
    };
    for (key, value) in flat {
        let (_, new) = FLAT_KEYS
            .iter()
            .find(|(old, _)| *old == key)
            .ok_or_else(|| ConfigError::Toml(format!("unknown key `train.{key}`")))?;
        let (section, field) = new.split_once('.').expect("FLAT_KEYS name section.key");
        table
            .entry(section)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| ConfigError::Toml(format!("`{section}` is not a section")))?
            .insert(field.into(), value);
    }
    Ok(table)
}
