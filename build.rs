//! clarabel's PSD cones call LAPACK through FFI; link the system OpenBLAS (libopenblas-dev).
//! Also records the compiler version for `platoon bench` reports.
fn main() {
    println!("cargo:rustc-link-lib=dylib=openblas");
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = std::process::Command::new(rustc)
        .arg("--version")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|v| v.trim().to_string())
        .unwrap_or_else(|| "rustc ?".into());
    println!("cargo:rustc-env=PE_RUSTC_VERSION={version}");
    println!("cargo:rerun-if-changed=build.rs");
}
