//! Mutation fuzzing of every reader of outside data, under `cargo test`: valid seeds are
//! mutated (bit flips, byte edits, truncation, splices, numeric tokens replaced by NaN,
//! infinities, huge or negative values, repeated lines) and fed to the reader, which must
//! return `Ok` or an error — never panic, never hang. `TTL_FUZZ_ITERS=N` sets the
//! executions per target (default 2000); long runs: `TTL_FUZZ_ITERS=100000 cargo test
//! --release --test it fuzz:: -- --nocapture`. Every crash found became a row of
//! `tests/it/catalogue.rs` or a unit test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};

#[path = "../../fuzz/src/targets.rs"]
mod targets;
use targets::targets;

const TOKENS: &[&str] = &[
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "0",
    "-0",
    "-1",
    "4294967296",
    "99999999999999999999",
    "-10",
    "1e-320",
    "",
    " ",
    "\t",
    "\n",
    ",",
    "null",
    "[]",
    "{}",
    "\"\"",
    "-",
    ".",
    "e",
    "0x10",
    "true",
];

fn mutate(rng: &mut ChaCha8Rng, seed: &[u8]) -> Vec<u8> {
    let mut b = seed.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        let n = b.len();
        match rng.random_range(0..9) {
            0 if n > 0 => {
                let i = rng.random_range(0..n);
                b[i] ^= 1 << rng.random_range(0..8);
            }
            1 if n > 0 => {
                let i = rng.random_range(0..n);
                b[i] = rng.random();
            }
            2 => {
                let i = rng.random_range(0..=n);
                let k = rng.random_range(1..8);
                let ins: Vec<u8> = (0..k).map(|_| rng.random()).collect();
                b.splice(i..i, ins);
            }
            3 if n > 0 => {
                let i = rng.random_range(0..n);
                let j = (i + rng.random_range(1..16)).min(n);
                b.drain(i..j);
            }
            4 => b.truncate(rng.random_range(0..=n)),
            5 if n > 0 => {
                // Duplicate a range (up to 64 times: long lines, repeated records).
                let i = rng.random_range(0..n);
                let j = (i + rng.random_range(1..64)).min(n);
                let piece = b[i..j].to_vec();
                for _ in 0..rng.random_range(1..64) {
                    b.splice(j..j, piece.iter().copied());
                }
            }
            _ => {
                // Replace a token (between separators) by a hostile one.
                let sep = |c: u8| {
                    c == b' ' || c == b'\n' || c == b',' || c == b':' || c == b'[' || c == b']'
                };
                let starts: Vec<usize> = (0..n).filter(|&i| i == 0 || sep(b[i - 1])).collect();
                if let Some(&s) = starts.get(rng.random_range(0..starts.len().max(1))) {
                    let e = (s..n).find(|&i| sep(b[i])).unwrap_or(n);
                    let t = TOKENS[rng.random_range(0..TOKENS.len())];
                    b.splice(s..e, t.bytes());
                }
            }
        }
    }
    b
}

#[test]
fn no_reader_panics_or_hangs_on_mutated_input() {
    let iters: usize = std::env::var("TTL_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2000);
    let dir = tempfile::tempdir().unwrap();
    let mut total = 0usize;
    let t_all = Instant::now();
    // `TTL_FUZZ_TARGETS=session,run_record` runs only those (long runs of a few readers).
    let only: Option<Vec<String>> = std::env::var("TTL_FUZZ_TARGETS")
        .ok()
        .map(|v| v.split(',').map(str::to_string).collect());
    for t in targets() {
        if only.as_ref().is_some_and(|o| !o.iter().any(|x| x == t.id)) {
            continue;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0x5eed ^ t.name.len() as u64);
        let t0 = Instant::now();
        let mut slowest = Duration::ZERO;
        for i in 0..iters {
            let seed = &t.seeds[i % t.seeds.len()];
            let input = if i < t.seeds.len() {
                seed.clone()
            } else {
                mutate(&mut rng, seed)
            };
            let s = Instant::now();
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                (t.run)(&input, dir.path())
            }));
            let took = s.elapsed();
            slowest = slowest.max(took);
            if i < t.seeds.len() {
                assert!(
                    matches!(r, Ok(true)),
                    "{}: seed {i} is not accepted (a reader refusing everything would pass the fuzzer)",
                    t.name
                );
            }
            if r.is_err() {
                // Kept after the test (the temporary folder is removed on unwind).
                let p = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
                    .join(format!("crash-{}.bin", t.id));
                std::fs::write(&p, &input).unwrap();
                panic!(
                    "{}: a panic on input {i} ({:?})",
                    t.name,
                    String::from_utf8_lossy(&input)
                );
            }
            assert!(
                took < Duration::from_secs(5),
                "{}: input {i} took {took:?}",
                t.name
            );
        }
        total += iters;
        eprintln!(
            "{:<42} {iters:>8} executions in {:>7.2} s, slowest {:.1} ms",
            t.name,
            t0.elapsed().as_secs_f64(),
            slowest.as_secs_f64() * 1000.0
        );
    }
    eprintln!(
        "{total} executions in {:.1} s",
        t_all.elapsed().as_secs_f64()
    );
}

/// Every target's seeds are accepted by its reader.
#[test]
fn every_targets_seeds_are_accepted() {
    let dir = tempfile::tempdir().unwrap();
    for t in targets() {
        for (i, seed) in t.seeds.iter().enumerate() {
            assert!((t.run)(seed, dir.path()), "{}: seed {i} is refused", t.name);
        }
    }
}

/// The seeds of the session and run-record targets read back what they hold (a reader that
/// refused everything would pass the fuzzer; it must not pass this).
#[test]
fn the_session_and_run_record_seeds_parse() {
    let dir = tempfile::tempdir().unwrap();
    for t in targets() {
        for (i, seed) in t.seeds.iter().enumerate() {
            let p = dir.path().join(format!("{}-{i}.json", t.id));
            std::fs::write(&p, seed).unwrap();
            match t.id {
                "session" => {
                    let s = time_to_label::review::Session::load(&p).unwrap();
                    assert_eq!(s.tracks.len(), 1);
                    assert!(!s.decisions.history().is_empty() && s.decisions.can_redo());
                }
                "run_record" => {
                    let r = time_to_label::pipeline::batch::read_run_record(&p).unwrap();
                    assert_eq!(r.shard, (1, 2));
                    assert_eq!(r.inputs.len(), 1);
                }
                _ => {}
            }
        }
    }
}
