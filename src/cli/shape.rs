//! `ttl shape-space`.

use super::*;

pub(super) fn run_shape(cmd: ShapeCommand) -> Result<ExitCode> {
    use time_to_label::shape::ShapeSpace;
    let (space, what) = match cmd {
        ShapeCommand::Build { out, components } => {
            let space = ShapeSpace::build(components)?;
            fsutil::write_atomic(&out, space.to_json().as_bytes())?;
            (space, format!("written to {}", out.display()))
        }
        ShapeCommand::Info { file: Some(f) } => (ShapeSpace::read(&f)?, f.display().to_string()),
        ShapeCommand::Info { file: None } => (ShapeSpace::builtin()?, "built in".to_string()),
    };
    println!(
        "shape space ({what}): {} vertices, {} triangles, {} components",
        space.vertices,
        space.triangles.len(),
        space.k()
    );
    let mut cum = 0.0;
    for (i, (ev, sd)) in space
        .explained_variance
        .iter()
        .zip(&space.stddev)
        .enumerate()
    {
        cum += ev;
        let rms = sd / (space.vertices as f64).sqrt();
        println!(
            "  component {}: explains {:5.1} % (cumulative {:5.1} %), σ {rms:.3} m RMS per vertex",
            i + 1,
            ev * 100.0,
            cum * 100.0
        );
    }
    println!(
        "models: {}",
        space
            .models
            .iter()
            .map(|m| m.name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(ExitCode::SUCCESS)
}
