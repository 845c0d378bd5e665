//! clarabel's PSD cones call LAPACK through FFI; link the system OpenBLAS (libopenblas-dev).
//! Also records the compiler version for `platoon bench` reports, and the git commit the
//! build comes from for the `tool.git` of every output (empty outside a checkout: the build
//! never fails for want of git).
use std::path::PathBuf;
use std::process::Command;

/// `git ARGS` in the package folder, trimmed; None when git or the checkout is missing.
fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .ok()?;
    let text = String::from_utf8(out.stdout).ok()?;
    (out.status.success() && !text.trim().is_empty()).then(|| text.trim().to_string())
}

fn main() {
    println!("cargo:rustc-link-lib=dylib=openblas");
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let version = Command::new(rustc)
        .arg("--version")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|v| v.trim().to_string())
        .unwrap_or_else(|| "rustc ?".into());
    println!("cargo:rustc-env=PE_RUSTC_VERSION={version}");
    let commit = git(&["rev-parse", "HEAD"]).filter(|c| c.chars().all(|ch| ch.is_ascii_hexdigit()));
    println!(
        "cargo:rustc-env=PE_GIT_COMMIT={}",
        commit.unwrap_or_default()
    );
    println!("cargo:rerun-if-changed=build.rs");
    // A new commit or checkout moves HEAD or the branch it names: rebuild then. Only files
    // that exist are named (a missing one would rerun this script on every build).
    let mut watched = vec!["HEAD".to_string()];
    if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watched.push(branch);
    }
    watched.push("packed-refs".into());
    for name in watched {
        if let Some(path) = git(&["rev-parse", "--git-path", &name]) {
            let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(path);
            if path.exists() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        }
    }
}
