//! With the `sim` feature, puts the MuJoCo library directory (`.cargo/config.toml`'s
//! MUJOCO_DYNAMIC_LINK_DIR, filled by `scripts/setup-mujoco.sh`) on the binary's rpath, so `wbwam`
//! runs without LD_LIBRARY_PATH.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if std::env::var_os("CARGO_FEATURE_SIM").is_some() {
        if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
            println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
        }
    }
}
