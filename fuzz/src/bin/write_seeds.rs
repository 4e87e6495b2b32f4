//! Writes every target's seeds to `DIR/<id>/seed-N` (the starting corpora of `tools/fuzz.sh`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

fn main() {
    let dir = std::env::args().nth(1).expect("usage: write_seeds DIR");
    for t in time_to_label_fuzz::targets::targets() {
        let d = std::path::Path::new(&dir).join(t.id);
        std::fs::create_dir_all(&d).unwrap();
        for (i, s) in t.seeds.iter().enumerate() {
            std::fs::write(d.join(format!("seed-{i}")), s).unwrap();
        }
        println!("{}", t.id);
    }
}
