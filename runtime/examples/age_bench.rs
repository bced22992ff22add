//! Times the full combined model (issue 6's performance goal): one 1024² photo with given
//! landmarks, fitted once and aged to six target ages, with per-stage seconds.
//!
//! `cargo run --release -p faceage --example age_bench -- MODEL PHOTO LANDMARKS AGE`
//! (the demo's `out/model.faceage` and `out/phantom/demo/portrait.{png,pts}` fit). The
//! goal is under 5 s in total on the 2-core machine; the ratio to it is printed, as is the
//! same series without detail (model-space ageing only) measured in the same run, and the
//! fit without the shape refinement (done by default when the model has a texture model).

use std::time::Instant;

use faceage::fit_refine::RefineOptions;
use faceage::{load_model, read_photo, read_pts, AgeOptions, Ager, Components};

const TARGETS: [f32; 6] = [25.0, 35.0, 45.0, 55.0, 65.0, 75.0];
const GOAL_SECONDS: f64 = 5.0;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model, photo, landmarks, age] = args.as_slice() else {
        return Err("usage: age_bench MODEL PHOTO LANDMARKS AGE".into());
    };
    let age: f32 = age.parse()?;
    let model = load_model(std::path::Path::new(model))?;
    let photo = read_photo(std::path::Path::new(photo))?;
    let landmarks = read_pts(std::path::Path::new(landmarks))?;
    println!(
        "photo {}×{}, {} target ages, {} threads",
        photo.width,
        photo.height,
        TARGETS.len(),
        rayon::current_num_threads()
    );

    let started = Instant::now();
    let mut options = AgeOptions::default();
    options.detail.series = Some((TARGETS[0], TARGETS[TARGETS.len() - 1]));
    let refined = options.refine.applies_to(&model);
    let unrefined_options =
        AgeOptions { refine: RefineOptions { enabled: false, ..options.refine.clone() }, ..options.clone() };
    let ager = Ager::new(&model, photo.clone(), &landmarks, age, options)?;
    let fit_seconds = started.elapsed().as_secs_f64();
    println!(
        "fit + light + receiver texture: {fit_seconds:.3} s ({}; landmark rms {:.2} px)",
        if refined { "with the shape refinement" } else { "no shape refinement" },
        ager.fit().rms_px
    );
    let (mut render, mut warp, mut detail, mut shading) = (0.0, 0.0, 0.0, 0.0);
    for &target in &TARGETS {
        let clock = Instant::now();
        let aged = ager.age_to(target)?;
        let s = &aged.stats;
        println!(
            "  → {target:>4}: {:.3} s (render {:.3}, warp {:.3}, detail {:.3} [{} donor {:?}, {} spots], shading {:.3})",
            clock.elapsed().as_secs_f64(),
            s.render_seconds,
            s.warp_seconds,
            s.detail_seconds,
            s.detail.method,
            s.detail.donor,
            s.detail.spots_added,
            s.shading_seconds
        );
        render += s.render_seconds;
        warp += s.warp_seconds;
        detail += s.detail_seconds;
        shading += s.shading_seconds;
    }
    let total = started.elapsed().as_secs_f64();
    println!(
        "stages: fit {fit_seconds:.3}, render {render:.3}, warp {warp:.3}, detail {detail:.3}, shading {shading:.3}"
    );
    println!("combined model, 6 ages: {total:.2} s = {:.2} × the {GOAL_SECONDS} s goal", total / GOAL_SECONDS);

    let clock = Instant::now();
    let model_space = Components {
        details: faceage::details::receiver::DetailMode::Off,
        spots: false,
        ..AgeOptions::default().components()
    };
    for &target in &TARGETS {
        ager.age_to_with(target, &model_space)?;
    }
    let baseline = clock.elapsed().as_secs_f64();
    println!(
        "baseline (same fit, model-space ageing without detail), 6 ages: {baseline:.2} s; detail costs {:.2}× it",
        (total - fit_seconds) / baseline.max(1e-9)
    );
    if refined {
        let clock = Instant::now();
        let plain = Ager::new(&model, photo, &landmarks, age, unrefined_options)?;
        let plain_seconds = clock.elapsed().as_secs_f64();
        println!(
            "fit without the shape refinement (same run): {plain_seconds:.3} s (landmark rms {:.2} px); \
             the refinement costs {:.3} s",
            plain.fit().rms_px,
            fit_seconds - plain_seconds
        );
    }
    Ok(())
}
