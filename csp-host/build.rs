//! Build script: only does something with the `mujoco` feature.
//!
//! With it, checks that `bash scripts/setup-mujoco.sh` has put MuJoCo where `.cargo/config.toml`
//! says (`MUJOCO_DYNAMIC_LINK_DIR` for the library, `CSP_MUJOCO_ASSETS` for Gymnasium's model
//! files), passes the model directory on to the crate (the model files are embedded with
//! `include_str!`) and adds an rpath to the library directory, so `cargo test --features mujoco`
//! and `target/*/csp` find `libmujoco.so.3.17.0` without `LD_LIBRARY_PATH`.

use std::path::Path;

const SETUP: &str = "run `bash scripts/setup-mujoco.sh` from the repository root first";
const MODELS: [&str; 4] = [
    "inverted_double_pendulum.xml",
    "hopper.xml",
    "walker2d_v5.xml",
    "half_cheetah.xml",
];

fn main() {
    println!("cargo::rerun-if-changed=build.rs");
    if std::env::var_os("CARGO_FEATURE_MUJOCO").is_none() {
        return;
    }
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo::rerun-if-env-changed=CSP_MUJOCO_ASSETS");
    let lib = std::env::var("MUJOCO_DYNAMIC_LINK_DIR").unwrap_or_else(|_| {
        panic!("the `mujoco` feature needs MUJOCO_DYNAMIC_LINK_DIR (.cargo/config.toml sets it); {SETUP}")
    });
    let assets = std::env::var("CSP_MUJOCO_ASSETS").unwrap_or_else(|_| {
        panic!("the `mujoco` feature needs CSP_MUJOCO_ASSETS (.cargo/config.toml sets it); {SETUP}")
    });
    let so = Path::new(&lib).join("libmujoco.so");
    if !so.is_file() {
        panic!(
            "the `mujoco` feature needs {} (MuJoCo 3.17.0); {SETUP}",
            so.display()
        );
    }
    println!("cargo::rerun-if-changed={}", so.display());
    for m in MODELS {
        let p = Path::new(&assets).join(m);
        if !p.is_file() {
            panic!(
                "the `mujoco` feature needs the model file {}; {SETUP}",
                p.display()
            );
        }
        println!("cargo::rerun-if-changed={}", p.display());
    }
    println!("cargo::rustc-env=CSP_MUJOCO_ASSETS={assets}");
    println!("cargo::rustc-link-arg=-Wl,-rpath,{lib}");
}
