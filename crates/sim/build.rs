//! Puts the MuJoCo library directory on the rpath of this crate's tests, so they run without
//! LD_LIBRARY_PATH. The directory is `.cargo/config.toml`'s MUJOCO_DYNAMIC_LINK_DIR, filled by
//! `scripts/setup-mujoco.sh`.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
