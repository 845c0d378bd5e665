//! clarabel's PSD cones call LAPACK through FFI; link the system OpenBLAS (libopenblas-dev).
fn main() {
    println!("cargo:rustc-link-lib=dylib=openblas");
}
