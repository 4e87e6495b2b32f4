//! Tells the tests whether the shared KITTI data is beside this clone: with it they run
//! (`cfg(shared_kitti)`); without it they are reported as ignored with the reason, never as
//! passed. `TTL_REQUIRE_SHARED=1` (set by CI) makes its absence a build error instead.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(shared_kitti)");
    println!("cargo::rerun-if-env-changed=TTL_REQUIRE_SHARED");
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let data = std::path::Path::new(&dir).join("../shared/data/kitti");
    println!(
        "cargo::rerun-if-changed={}",
        data.join("tracking").display()
    );
    if data.join("tracking").is_dir() {
        println!("cargo::rustc-cfg=shared_kitti");
    } else if std::env::var_os("TTL_REQUIRE_SHARED").is_some() {
        // A build script has no error channel but its exit code.
        eprintln!(
            "TTL_REQUIRE_SHARED is set but the shared KITTI data is not at {}",
            data.display()
        );
        std::process::exit(1);
    }
}
