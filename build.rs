//! Tells the tests whether the shared KITTI data (`cfg(shared_kitti)`) and the perf
//! workload (`cfg(shared_perf)`) are beside this clone: with them they run; without them
//! they are reported as ignored with the reason, never as passed. `TTL_REQUIRE_SHARED=1`
//! (set by CI) makes the KITTI data's absence a build error instead.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(shared_kitti)");
    println!("cargo::rustc-check-cfg=cfg(shared_perf)");
    println!("cargo::rerun-if-env-changed=TTL_REQUIRE_SHARED");
    let dir = std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| ".".into());
    let data = std::path::Path::new(&dir).join("../shared/data/kitti");
    println!(
        "cargo::rerun-if-changed={}",
        data.join("tracking").display()
    );
    let perf = std::path::Path::new(&dir).join("../shared/perf/workload.json");
    println!("cargo::rerun-if-changed={}", perf.display());
    if perf.is_file() {
        println!("cargo::rustc-cfg=shared_perf");
    }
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
