//! The CPU features a build relies on: `.cargo/config.toml` builds x86-64 for x86-64-v3,
//! whose AVX2 and FMA instructions a CPU without them cannot run (it would stop the
//! program with an illegal instruction, anywhere), so `ttl` checks before it starts.

/// The vector instructions this build was compiled for, as the benchmark reports them.
pub fn build_simd() -> &'static str {
    if cfg!(target_feature = "avx512f") {
        "avx512"
    } else if cfg!(target_feature = "avx2") {
        "avx2"
    } else if cfg!(target_feature = "sse2") {
        "sse2"
    } else if cfg!(target_feature = "neon") {
        "neon"
    } else {
        "scalar"
    }
}

/// The features this build was compiled for that the CPU lacks, by the `flags` line of
/// `/proc/cpuinfo` (empty where none is missing, or where it cannot tell: elsewhere than
/// Linux, or without a readable cpuinfo). `std::is_x86_feature_detected!` cannot tell:
/// it answers true for any feature the build was compiled with.
pub fn missing_features() -> Vec<&'static str> {
    use std::io::BufRead;
    let wanted = compiled_features();
    if wanted.is_empty() {
        return wanted;
    }
    let Ok(file) = std::fs::File::open("/proc/cpuinfo") else {
        return Vec::new();
    };
    // Only the first processor's flags: on a many-core machine the whole file is large.
    let flags = std::io::BufReader::new(file)
        .lines()
        .map_while(std::result::Result::ok)
        .find(|l| l.starts_with("flags"));
    flags.map_or_else(Vec::new, |l| missing_from(&l, &wanted))
}

/// The x86 features checked that this build was compiled for.
fn compiled_features() -> Vec<&'static str> {
    [
        ("avx", cfg!(target_feature = "avx")),
        ("avx2", cfg!(target_feature = "avx2")),
        ("fma", cfg!(target_feature = "fma")),
        ("bmi2", cfg!(target_feature = "bmi2")),
        ("avx512f", cfg!(target_feature = "avx512f")),
    ]
    .into_iter()
    .filter_map(|(f, on)| on.then_some(f))
    .collect()
}

/// Of `wanted`, the features missing from the first `flags` line of `cpuinfo` (none
/// where it has no such line).
fn missing_from(cpuinfo: &str, wanted: &[&'static str]) -> Vec<&'static str> {
    let Some(flags) = cpuinfo.lines().find_map(|l| {
        l.strip_prefix("flags")
            .and_then(|r| r.trim_start().strip_prefix(':'))
    }) else {
        return Vec::new();
    };
    let have: Vec<&str> = flags.split_whitespace().collect();
    wanted
        .iter()
        .copied()
        .filter(|f| !have.contains(f))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_features_are_read_off_the_flags_line() {
        let cpu = "processor\t: 0\nflags\t\t: fpu sse2 avx avx2 bmi2\nbugs\t\t: spectre\n";
        assert_eq!(
            missing_from(cpu, &["avx", "avx2", "fma", "bmi2"]),
            vec!["fma"]
        );
        assert!(missing_from(cpu, &["avx2"]).is_empty());
        // No flags line (another architecture's cpuinfo): nothing known to be missing.
        assert!(missing_from("processor : 0\nFeatures : neon\n", &["avx2"]).is_empty());
    }

    #[test]
    fn this_machine_runs_this_build() {
        // The tests run, so the CPU has what the build needs; the check must agree.
        assert_eq!(missing_features(), Vec::<&str>::new());
    }
}
