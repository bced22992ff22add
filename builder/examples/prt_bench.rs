//! PRT bake throughput on the phantom reference head:
//! `cargo run --release -p faceage-builder --example prt_bench [rays] [repeats] [k]`;
//! eval-prt with the options the CLI does not expose yet:
//! `prt_bench eval MODEL REPORT.json [rays] [reference_rays] [faces_per_distance]`;
//! a MoMo-PRT bake with expressions:
//! `prt_bench bake MODEL OUT [shape_k] [expression_k] [rays] [extent] [shapes] [checkpoint_dir]`;
//! ray throughput of the bake traversals on a model's mean shape (e.g. the ICT neutral head):
//! `prt_bench rays MODEL [rays] [repeats]`;
//! one new shape's MoMo-PRT shading with the quantised maps (fused and via transfer vectors) against the
//! f32 maps of format 6, interleaved, and the speed-ups over a full bake:
//! `prt_bench shade MODEL [repeats] [full_bakes]`.

use faceage_builder::phantom::head::reference_head;
use faceage_builder::phantom::identity::identity_modes;
use faceage_builder::prt::{
    bake_ambient, bake_momo_prt, bake_momo_prt_with_expression, bake_transfer, bake_transfer_with, eval_prt,
    ray_disagreements, BakeOptions, EvalOptions, MomoOptions, MomoOutcome, Traversal,
};
use faceage_formats::model::LinearModel;
use obvhs::BvhBuildParams;
use std::time::Instant;

/// The MoMo-PRT transfer of format 6 (f32 maps, one row sum at a time), kept here as the
/// baseline of `shade`.
fn transfer_f32(prt: &faceage_formats::prt::PrtModel, maps: &[f32], theta: &[f32]) -> Vec<[f32; 9]> {
    use rayon::prelude::*;
    let cols = prt.map_columns();
    let x = prt.map_inputs(theta, &[]);
    let len = prt.map_len();
    let dark = &prt.dark;
    let mut out = vec![[0.0f32; 9]; prt.vertex_count as usize];
    out.par_chunks_mut(512).enumerate().for_each(|(c, slots)| {
        let first = c * 512;
        let mut d = dark.partition_point(|&v| (v as usize) < first);
        let mut m = first - d;
        for (k, slot) in slots.iter_mut().enumerate() {
            if dark.get(d).is_some_and(|&v| v as usize == first + k) {
                d += 1;
                continue;
            }
            let w = &maps[m * len..(m + 1) * len];
            *slot = std::array::from_fn(|j| w[j * cols..(j + 1) * cols].iter().zip(&x).map(|(a, b)| a * b).sum());
            m += 1;
        }
    });
    out
}

/// `shade MODEL [repeats] [full_bakes]`: see the module header. Faces at 1σ along seeded
/// random directions of the maps' shape components, the side light of eval-prt.
fn shade_bench(args: &[String]) {
    use faceage::prt::{shade, shade_momo, transfer_with_expression};
    use faceage_builder::prt::eval::{random_direction, side_light};
    use faceage_builder::prt::momo::{face_instance, LightMesh};
    let model = faceage_formats::container::load_model(std::path::Path::new(&args[2])).expect("model");
    let prt = model.prt.as_ref().expect("PRT section");
    let num = |i: usize| args.get(i).and_then(|s| s.parse::<usize>().ok());
    let (repeats, full_bakes) = (num(3).unwrap_or(200), num(4).unwrap_or(3));
    let maps = prt.dequantised_maps();
    let k = prt.shape_components as usize;
    let light = side_light();
    println!(
        "{}: {} vertices ({} dark), {} values/vertex; maps (i16 constant, i8 coefficients) {:.2} MB, f32 {:.2} MB; {} threads",
        args[2],
        prt.vertex_count,
        prt.dark.len(),
        prt.map_len(),
        prt.map_bytes() as f64 / 1e6,
        maps.len() as f64 * 4e-6,
        rayon::current_num_threads()
    );
    let names = ["face_instance", "f32 transfer + shade", "integer transfer + shade", "integer shade_momo (fused)"];
    let mut times: Vec<Vec<f64>> = vec![Vec::new(); 4];
    let (mut worst, mut sum2, mut count) = (0.0f32, 0.0f64, 0usize);
    for r in 0..repeats {
        let theta = random_direction(k, 1, r as u64, 1.0);
        // Rotate the order so that no variant always runs right after another.
        for v in (0..4).map(|i| (i + r) % 4) {
            let start = Instant::now();
            let s = match v {
                0 => {
                    std::hint::black_box(face_instance(&model.shape, None, &theta, &[]).expect("shape"));
                    Vec::new()
                }
                1 => shade(&transfer_f32(prt, &maps, &theta), &light),
                2 => shade(&transfer_with_expression(prt, &theta, &[]).expect("transfer"), &light),
                _ => shade_momo(prt, &theta, &[], &light).expect("shade"),
            };
            times[v].push(start.elapsed().as_secs_f64());
            std::hint::black_box(s);
        }
        if r < 20 {
            // Quantisation against the f32 maps it came from, in shading (white = 0.438).
            let a = shade(&transfer_f32(prt, &maps, &theta), &light);
            let b = shade_momo(prt, &theta, &[], &light).expect("shade");
            for (x, y) in a.iter().zip(&b) {
                for c in 0..3 {
                    worst = worst.max((x[c] - y[c]).abs());
                    sum2 += ((x[c] - y[c]) as f64).powi(2);
                    count += 1;
                }
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let med: Vec<f64> = times.iter_mut().map(median).collect();
    for (name, t) in names.iter().zip(&med) {
        println!("{name:>24}: median {:.3} ms over {repeats}", t * 1e3);
    }
    println!(
        "fused vs f32 transfer + shade: ×{:.2}; integer transfer + shade vs f32: ×{:.2}",
        med[1] / med[3],
        med[1] / med[2]
    );
    println!(
        "shading difference integer fused vs f32 maps (f32 arithmetic of both): max {worst:.2e}, rms {:.2e} (side light, white 0.438)",
        (sum2 / count.max(1) as f64).sqrt()
    );
    if full_bakes == 0 {
        return;
    }
    // Full PRT of one new face as eval-prt times it: draw, bake at the training rays, shade.
    let mean = faceage_builder::prt::shape_instance(&model.shape, &[]).expect("mean");
    let light_mesh = LightMesh::new(&mean, &model.mesh.triangles, &model.mesh.transparent_vertices()).expect("mesh");
    let bake = BakeOptions { rays_per_vertex: prt.rays_per_vertex as usize, seed: 1 };
    let mut full = Vec::new();
    for f in 0..full_bakes {
        let theta = random_direction(k, 1, f as u64, 1.0);
        let start = Instant::now();
        let p = face_instance(&model.shape, None, &theta, &[]).expect("shape");
        let t = light_mesh.bake(&p, &bake, None).expect("bake");
        std::hint::black_box(shade(&t, &light));
        full.push(start.elapsed().as_secs_f64());
    }
    let f = median(&mut full);
    println!(
        "full bake {:.3} s (median of {full_bakes}); speed-up draw + MoMo vs full: f32 transfer + shade ×{:.0}, integer transfer + shade ×{:.0}, fused ×{:.0}",
        f,
        f / (med[0] + med[1]),
        f / (med[0] + med[2]),
        f / (med[0] + med[3])
    );
}

/// `eval MODEL REPORT [rays] [reference_rays] [faces_per_distance]`.
fn eval(args: &[String]) {
    let model = faceage_formats::container::load_model(std::path::Path::new(&args[2])).expect("model");
    let num = |i: usize| args.get(i).and_then(|s| s.parse::<usize>().ok());
    let options = EvalOptions {
        rays_per_vertex: num(4).unwrap_or(256),
        reference_rays: num(5),
        faces_per_distance: num(6).unwrap_or(10),
        ..EvalOptions::default()
    };
    let report = eval_prt(&model, &options).expect("eval-prt");
    let json = serde_json::to_string_pretty(&report).expect("json");
    std::fs::write(&args[3], &json).expect("write report");
    println!("{json}");
}

/// `bake MODEL OUT [shape_k] [expression_k] [rays] [extent] [shapes] [checkpoint_dir]`.
fn bake(args: &[String]) {
    let mut model = faceage_formats::container::load_model(std::path::Path::new(&args[2])).expect("model");
    let num = |i: usize| args.get(i).and_then(|s| s.parse::<usize>().ok());
    let options = MomoOptions {
        components: num(4).unwrap_or(6),
        expression_components: num(5).unwrap_or(2),
        bake: BakeOptions { rays_per_vertex: num(6).unwrap_or(256), seed: 1 },
        extent_sigma: args.get(7).and_then(|s| s.parse().ok()).unwrap_or(1.0),
        training_shapes: num(8).unwrap_or(600),
        checkpoint: args.get(9).map(std::path::PathBuf::from),
        ..MomoOptions::default()
    };
    let (out, stats) =
        bake_momo_prt_with_expression(&model.shape, model.expression.as_ref(), &model.mesh.triangles, &options)
            .expect("MoMo-PRT bake");
    let MomoOutcome::Done(prt) = out else { unreachable!("no interruption requested") };
    println!(
        "MoMo-PRT: {} shapes baked ({} resumed) in {:.1} s, {:.2} M rays/s, {} map values/vertex ({:.2} MB quantised); \
         largest |W| {:.4}, max quantisation error {:.3e}",
        stats.baked,
        stats.resumed,
        stats.seconds,
        stats.rays as f64 / stats.seconds.max(1e-9) / 1e6,
        prt.map_len(),
        prt.map_bytes() as f64 / 1e6,
        stats.largest_map_value,
        stats.max_quantisation_error
    );
    model.prt = Some(prt);
    faceage_formats::container::save_model(&model, std::path::Path::new(&args[3])).expect("save");
}

/// `cross MODEL CHECKPOINT_DIR REFERENCE_CACHE SHAPES [seed] [axial]`: refits the maps of a
/// central composite bake (k = the model's PRT components, all 2^k corners first, then
/// axial points (default ±2) and centres as the model's PRT section was baked) from its checkpoints with
/// and without θ_iθ_j cross columns (which the format cannot hold yet), and measures
/// both against eval-prt's cached references (faces-per-distance 3, seed 1).
fn cross(args: &[String]) {
    use faceage::prt::shade;
    use faceage_builder::prt::eval::{framing_camera, pixel_rms, random_direction, side_light, white};
    use faceage_builder::prt::Transfer;
    use nalgebra::DMatrix;
    let model = faceage_formats::container::load_model(std::path::Path::new(&args[2])).expect("model");
    let prt = model.prt.as_ref().expect("PRT section");
    let (ck, refs) = (std::path::Path::new(&args[3]), std::path::Path::new(&args[4]));
    let n: usize = args[5].parse().expect("shapes");
    let seed: u64 = args.get(6).and_then(|s| s.parse().ok()).unwrap_or(1);
    let a: f64 = args.get(7).and_then(|s| s.parse().ok()).unwrap_or(2.0);
    let k = prt.shape_components as usize;
    let nv = prt.vertex_count as usize;
    let read = |p: &std::path::Path| -> Vec<Transfer> {
        let b = std::fs::read(p).expect("checkpoint");
        b[20..20 + nv * 36]
            .chunks_exact(36)
            .map(|c| std::array::from_fn(|j| f32::from_le_bytes(c[4 * j..4 * j + 4].try_into().unwrap())))
            .collect()
    };
    let mut thetas: Vec<Vec<f64>> =
        (0..1usize << k).map(|m| (0..k).map(|i| if m >> i & 1 == 1 { 1.0 } else { -1.0 }).collect()).collect();
    let axial = (n - thetas.len()) / (2 * k);
    for _ in 0..axial {
        for i in 0..k {
            for s in [-a, a] {
                let mut p = vec![0.0; k];
                p[i] = s;
                thetas.push(p);
            }
        }
    }
    while thetas.len() < n {
        thetas.push(vec![0.0; k]);
    }
    let pairs: Vec<(usize, usize)> = (0..k).flat_map(|i| (i + 1..k).map(move |j| (i, j))).collect();
    // Columns: 0 quadratic, 1 with θ_iθ_j cross terms, 2 with θ_i³ (identifiable from
    // corners and axial points at another distance).
    let row = |t: &[f64], mode: usize| -> Vec<f64> {
        let mut r = vec![1.0];
        r.extend(t);
        r.extend(t.iter().map(|v| v * v));
        if mode == 1 {
            r.extend(pairs.iter().map(|&(i, j)| t[i] * t[j]));
        }
        if mode == 2 {
            r.extend(t.iter().map(|v| v * v * v));
        }
        r
    };
    let shapes: Vec<Vec<Transfer>> = (0..n).map(|s| read(&ck.join(format!("shape-{s:05}.prtck")))).collect();
    let fit = |mode: usize| -> Vec<f64> {
        let cols = row(&thetas[0], mode).len();
        let x = DMatrix::<f64>::from_fn(n, cols, |s, c| row(&thetas[s], mode)[c]);
        let pinv = x.pseudo_inverse(1e-12).expect("pinv");
        let mut w = vec![0.0f64; nv * 9 * cols];
        for (s, t) in shapes.iter().enumerate() {
            for v in 0..nv {
                for j in 0..9 {
                    for c in 0..cols {
                        w[(v * 9 + j) * cols + c] += pinv[(c, s)] * t[v][j] as f64;
                    }
                }
            }
        }
        w
    };
    let predict = |w: &[f64], theta: &[f64], mode: usize| -> Vec<Transfer> {
        let r = row(theta, mode);
        let cols = r.len();
        (0..nv)
            .map(|v| std::array::from_fn(|j| (0..cols).map(|c| w[(v * 9 + j) * cols + c] * r[c]).sum::<f64>() as f32))
            .collect()
    };
    let maps = [fit(0), fit(1), fit(2)];
    let lights = [faceage::render::ShLight::ambient([1.0; 3]), side_light()];
    let whites = lights.map(|l| white(&l));
    let mean = faceage_builder::prt::shape_instance(&model.shape, &[]).expect("mean");
    let camera = framing_camera(&mean, 256, 0.0);
    println!("distance: ambient quadratic, +cross, +cubic; shadow quadratic, +cross, +cubic (% of white)");
    let mut within = [0.0f64; 6];
    for di in 0..7 {
        let d = di as f32 * 0.5;
        let mut e = [0.0f64; 6];
        for f in 0..3 {
            let theta = random_direction(k, seed, (di * 3 + f) as u64, d);
            let t64: Vec<f64> = theta.iter().map(|&v| v as f64).collect();
            let reference = read(&refs.join(format!("face-{di}-{f}.prtck")));
            let positions = faceage_builder::prt::shape_instance(&model.shape, &theta).expect("shape");
            let mut face = [0.0f64; 6];
            for (mode, w) in maps.iter().enumerate() {
                let p = predict(w, &t64, mode);
                for (l, light) in lights.iter().enumerate() {
                    let r = shade(&reference, light);
                    face[3 * l + mode] =
                        pixel_rms(&camera, &positions, &model.mesh.triangles, &shade(&p, light), &r) / whites[l];
                }
            }
            println!(
                "  face {d}σ #{f}: ambient {:.3} {:.3} {:.3} %",
                100.0 * face[0],
                100.0 * face[1],
                100.0 * face[2]
            );
            e.iter_mut().zip(face).for_each(|(a, b)| *a += b / 3.0);
        }
        if di <= 4 {
            within.iter_mut().zip(e).for_each(|(a, b)| *a += b / 5.0);
        }
        println!("{d:4.1}: {}", e.map(|v| format!("{:.3}", 100.0 * v)).join(" "));
    }
    println!("0-2σ: {}", within.map(|v| format!("{:.3}", 100.0 * v)).join(" "));
}

/// CPU seconds used by this process so far (user + system, from /proc; 0 elsewhere): under
/// load from other processes they are a steadier measure than wall time.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name: utime and stime are fields 14 and 15.
    let rest = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = rest.split_whitespace().filter_map(|v| v.parse().ok()).collect();
    // `rest` starts at field 3 (state, not numeric, dropped), so utime is f[10]; the
    // clock ticks are taken as Linux's usual 100 per second.
    f.get(10).zip(f.get(11)).map_or(0.0, |(u, s)| (u + s) / 100.0)
}

/// `rays MODEL [rays] [repeats]`: full bakes (BVH build included) of the model's mean shape
/// with obvhs's one-ray-at-a-time CWBVH loop and with ray bundles, on 1 and 2 threads,
/// interleaved in one run so that the machine's load affects all alike; then the rays
/// whose yes/no differs and the largest transfer difference.
fn rays(args: &[String]) {
    let model = faceage_formats::container::load_model(std::path::Path::new(&args[2])).expect("model");
    let num = |i: usize| args.get(i).and_then(|s| s.parse::<usize>().ok());
    let (rays, repeats) = (num(3).unwrap_or(256), num(4).unwrap_or(3));
    let p = faceage_builder::prt::shape_instance(&model.shape, &[]).expect("mean shape");
    let t = &model.mesh.triangles;
    println!("{}: {} vertices, {} triangles, {rays} rays/vertex", args[2], p.len(), t.len());
    let options = BakeOptions { rays_per_vertex: rays, seed: 1 };
    let params = BvhBuildParams::very_slow_build();
    let methods = [("obvhs CWBVH, one ray", Traversal::Obvhs(params)), ("bundles", Traversal::Bundle(params))];
    let pools: Vec<rayon::ThreadPool> =
        [1, 2].iter().map(|&n| rayon::ThreadPoolBuilder::new().num_threads(n).build().expect("pool")).collect();
    let mut best = [[f64::MAX; 2]; 2];
    let mut build = [f64::MAX; 2];
    let mut best_cpu = [f64::MAX; 2];
    let total = (p.len() * rays) as f64;
    for r in 0..repeats {
        for (pi, pool) in pools.iter().enumerate() {
            for (mi, (name, method)) in methods.iter().enumerate() {
                let (start, cpu) = (Instant::now(), cpu_seconds());
                pool.install(|| bake_transfer_with(&p, t, &options, None, *method)).expect("bake");
                let s = start.elapsed().as_secs_f64();
                let c = cpu_seconds() - cpu;
                best[pi][mi] = best[pi][mi].min(s);
                best_cpu[mi] = best_cpu[mi].min(c);
                println!(
                    "run {r}, {} thread(s), {name:>20}: {s:.3} s, {:.2} M rays/s; {c:.2} CPU s, {:.2} M rays/CPU-s",
                    pi + 1,
                    total / s / 1e6,
                    total / c / 1e6
                );
            }
        }
        for (mi, (_, method)) in methods.iter().enumerate() {
            let start = Instant::now();
            faceage_builder::prt::bake::Tracer::with(&p, t, *method).expect("BVH");
            build[mi] = build[mi].min(start.elapsed().as_secs_f64());
        }
    }
    for (pi, b) in best.iter().enumerate() {
        println!(
            "best, {} thread(s): obvhs {:.2} M rays/s, bundles {:.2} M rays/s, ×{:.2}",
            pi + 1,
            total / b[0] / 1e6,
            total / b[1] / 1e6,
            b[0] / b[1]
        );
    }
    println!(
        "best per CPU second (any thread count): obvhs {:.2} M rays, bundles {:.2} M rays, ×{:.2}",
        total / best_cpu[0] / 1e6,
        total / best_cpu[1] / 1e6,
        best_cpu[0] / best_cpu[1]
    );
    println!("BVH build (1 thread, included above): obvhs {:.3} s, bundles {:.3} s", build[0], build[1]);
    let (differ, traced) = ray_disagreements(&p, t, &options, methods[0].1, methods[1].1).expect("check");
    let a = bake_transfer_with(&p, t, &options, None, methods[0].1).expect("bake");
    let b = bake_transfer_with(&p, t, &options, None, methods[1].1).expect("bake");
    let max = a.iter().zip(&b).flat_map(|(x, y)| x.iter().zip(y)).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    let identical = a.iter().zip(&b).filter(|(x, y)| x == y).count();
    println!(
        "check: {differ} of {traced} rays differ in hit/miss; {identical} of {} transfers bit-identical; max |Δt| {max:.3e} (one ray is {:.3e})",
        a.len(),
        0.2821 / rays as f32
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("cross") => return cross(&args),
        Some("eval") => return eval(&args),
        Some("bake") => return bake(&args),
        Some("rays") => return rays(&args),
        Some("shade") => return shade_bench(&args),
        _ => {}
    }
    let rays: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(256);
    let repeats: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    let head = reference_head();
    let (p, t) = (&head.positions, &head.mesh.triangles);
    println!(
        "reference head: {} vertices, {} triangles, {} rays/vertex, {} threads",
        p.len(),
        t.len(),
        rays,
        rayon::current_num_threads()
    );
    let mut best = f64::MAX;
    for r in 0..repeats {
        let start = Instant::now();
        let tr = bake_transfer(p, t, &BakeOptions { rays_per_vertex: rays, seed: 1 + r as u64 }, None).expect("bake");
        let s = start.elapsed().as_secs_f64();
        best = best.min(s);
        let dc: f32 = tr.iter().map(|v| v[0]).sum::<f32>() / tr.len() as f32;
        println!(
            "run {r}: {:.3} s, {:.2} M rays/s (incl. BVH build), mean DC {dc:.4}",
            s,
            (p.len() * rays) as f64 / s / 1e6
        );
    }
    println!("best: {:.2} M rays/s", (p.len() * rays) as f64 / best / 1e6);

    // BVH build settings against the old default (slow_build), interleaved in the same run so
    // that the machine's load affects all alike; occlusion is yes/no, so results must match.
    let options = BakeOptions { rays_per_vertex: rays, seed: 1 };
    let reference = bake_transfer(p, t, &options, None).expect("bake");
    let leaf = |n: u32| BvhBuildParams { max_prims_per_leaf: n, ..BvhBuildParams::slow_build() };
    let variants: Vec<(&str, BvhBuildParams)> = vec![
        ("slow_build (old default)", BvhBuildParams::slow_build()),
        ("medium_build", BvhBuildParams::medium_build()),
        ("very_slow_build (default)", BvhBuildParams::very_slow_build()),
        ("slow, no pre-split", BvhBuildParams { pre_split: false, ..BvhBuildParams::slow_build() }),
        ("slow, leaf ≤ 1", leaf(1)),
        ("slow, leaf ≤ 2", leaf(2)),
        ("slow, leaf ≤ 4", leaf(4)),
        ("slow, collapse cost 1", BvhBuildParams { collapse_traversal_cost: 1.0, ..BvhBuildParams::slow_build() }),
        // The first row again: the spread of the two is the run's noise.
        ("slow_build (again)", BvhBuildParams::slow_build()),
    ];
    let mut times = vec![f64::MAX; variants.len()];
    for _ in 0..repeats {
        for (i, (_, params)) in variants.iter().enumerate() {
            let start = Instant::now();
            let tr = bake_transfer_with(p, t, &options, None, Traversal::Bundle(*params)).expect("bake");
            times[i] = times[i].min(start.elapsed().as_secs_f64());
            assert!(tr == reference, "{}: the bake differs from the default BVH's", variants[i].0);
        }
    }
    for ((name, _), s) in variants.iter().zip(&times) {
        println!(
            "{name:>24}: {:.2} M rays/s, ×{:.3} vs slow_build (bit-identical)",
            (p.len() * rays) as f64 / s / 1e6,
            times[0] / s
        );
    }
    let start = Instant::now();
    let ambient = bake_ambient(p, t, &options, None).expect("ambient bake");
    let s = start.elapsed().as_secs_f64();
    println!(
        "ambient-only bake (delighting): {:.2} M rays/s, ×{:.3} vs the full bake; DC matches: {}",
        (p.len() * rays) as f64 / s / 1e6,
        times[0] / s,
        ambient.iter().zip(&reference).all(|(a, r)| (a - r[0] * (4.0 * std::f32::consts::PI).sqrt()).abs() < 1e-5)
    );

    // MoMo-PRT on the phantom's identity modes: all 2^k corners of the first k.
    let k: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3);
    let modes = identity_modes(&head, k.max(1), 1, &[]);
    let norms: Vec<f32> = modes.modes.iter().map(|m| m.iter().map(|v| v * v).sum::<f32>().sqrt()).collect();
    let shape = LinearModel {
        dim: 3 * p.len() as u32,
        mean: p.iter().flatten().copied().collect(),
        components: modes.modes.iter().zip(&norms).flat_map(|(m, n)| m.iter().map(move |v| v / n)).collect(),
        std_dev: norms,
    };
    let options = MomoOptions {
        components: k,
        training_shapes: 1 << k,
        bake: BakeOptions { rays_per_vertex: rays, seed: 1 },
        ..MomoOptions::default()
    };
    let (out, stats) = bake_momo_prt(&shape, t, &options).expect("MoMo-PRT bake");
    let MomoOutcome::Done(prt) = out else { unreachable!("no interruption requested") };
    println!(
        "MoMo-PRT: {} shapes in {:.1} s ({:.2} s/shape, {:.2} M rays/s); 600 shapes ≈ {:.0} s",
        stats.baked,
        stats.seconds,
        stats.seconds / stats.baked as f64,
        stats.rays as f64 / stats.seconds / 1e6,
        600.0 * stats.seconds / stats.baked as f64
    );
    let bytes = prt.map_bytes();
    println!(
        "PRT maps: {} bytes for k = {k} ({} values/vertex); as f32 {} bytes; a 9×9-matrix model would be {} bytes",
        bytes,
        prt.map_len(),
        prt.lit_count() * prt.map_len() * 4,
        bytes * 9,
    );
}
