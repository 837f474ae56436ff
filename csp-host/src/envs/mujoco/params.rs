//! The task parameters of the three `*-params` MuJoCo envs, written out from the model files'
//! body, joint and geom names (a test checks them against the loaded models).
//!
//! Each parameter is the exponent `k` of one multiplier, as in `rand_param_envs`' `RandomEnv` with
//! `log_scale_limit = 3`: every element of `body_mass`, `body_inertia`, `dof_damping` and
//! `geom_friction` is multiplied independently by `1.5^k` (`1.3^k` for damping), `k` uniform in
//! `[-3, 3)`, and the multiplier applies to the model file's value. The world body (mass and inertia
//! 0) is left out. The order is: all masses, all inertias (x, y, z per body), all dof dampings (one
//! dof per joint in these models, named after the joint), all frictions (slide, spin, roll per
//! geom).

use crate::envs::ParamSpec;

/// One exponent parameter, default 0 (the model file's value), `k` in `[-3, 3)` for train and test.
macro_rules! k_param {
    ($name:expr, $doc:expr) => {
        ParamSpec {
            name: $name,
            doc: $doc,
            default: 0.0,
            train: &[(-3.0, 3.0)],
            test: &[(-3.0, 3.0)],
            positive: false,
        }
    };
}

/// The parameter table of a model with the given non-world bodies, joints (one dof each) and geoms.
macro_rules! rand_params {
    (bodies: [$($b:literal),*], joints: [$($j:literal),*], geoms: [$($g:literal),*]) => {
        &[
            $(k_param!(
                concat!("body_mass.", $b),
                concat!("exponent k: multiplier 1.5^k of the mass of body `", $b, "`")
            ),)*
            $(
                k_param!(
                    concat!("body_inertia.", $b, ".x"),
                    concat!("exponent k: multiplier 1.5^k of the x diagonal inertia of body `", $b, "`")
                ),
                k_param!(
                    concat!("body_inertia.", $b, ".y"),
                    concat!("exponent k: multiplier 1.5^k of the y diagonal inertia of body `", $b, "`")
                ),
                k_param!(
                    concat!("body_inertia.", $b, ".z"),
                    concat!("exponent k: multiplier 1.5^k of the z diagonal inertia of body `", $b, "`")
                ),
            )*
            $(k_param!(
                concat!("dof_damping.", $j),
                concat!("exponent k: multiplier 1.3^k of the damping of joint `", $j, "`")
            ),)*
            $(
                k_param!(
                    concat!("geom_friction.", $g, ".slide"),
                    concat!("exponent k: multiplier 1.5^k of the sliding friction of geom `", $g, "`")
                ),
                k_param!(
                    concat!("geom_friction.", $g, ".spin"),
                    concat!("exponent k: multiplier 1.5^k of the torsional friction of geom `", $g, "`")
                ),
                k_param!(
                    concat!("geom_friction.", $g, ".roll"),
                    concat!("exponent k: multiplier 1.5^k of the rolling friction of geom `", $g, "`")
                ),
            )*
        ]
    };
}

/// `inverted_double_pendulum.xml`: 3 bodies, 3 joints, 5 geoms, so 3 + 9 + 3 + 15 = 30 parameters.
pub const INVERTED_DOUBLE_PENDULUM: &[ParamSpec] = rand_params!(
    bodies: ["cart", "pole", "pole2"],
    joints: ["slider", "hinge", "hinge2"],
    geoms: ["floor", "rail", "cart", "cpole", "cpole2"]
);

/// `hopper.xml`: 4 bodies, 6 joints, 5 geoms, so 4 + 12 + 6 + 15 = 37 parameters.
pub const HOPPER: &[ParamSpec] = rand_params!(
    bodies: ["torso", "thigh", "leg", "foot"],
    joints: ["rootx", "rootz", "rooty", "thigh_joint", "leg_joint", "foot_joint"],
    geoms: ["floor", "torso_geom", "thigh_geom", "leg_geom", "foot_geom"]
);

/// `walker2d_v5.xml`: 7 bodies, 9 joints, 8 geoms, so 7 + 21 + 9 + 24 = 61 parameters.
pub const WALKER2D: &[ParamSpec] = rand_params!(
    bodies: ["torso", "thigh", "leg", "foot", "thigh_left", "leg_left", "foot_left"],
    joints: [
        "rootx", "rootz", "rooty", "thigh_joint", "leg_joint", "foot_joint", "thigh_left_joint",
        "leg_left_joint", "foot_left_joint"
    ],
    geoms: [
        "floor", "torso_geom", "thigh_geom", "leg_geom", "foot_geom", "thigh_left_geom",
        "leg_left_geom", "foot_left_geom"
    ]
);
