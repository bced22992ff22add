//! PRT bake throughput on the phantom reference head:
//! `cargo run --release -p faceage-builder --example prt_bench [rays] [repeats]`.

use faceage_builder::phantom::head::reference_head;
use faceage_builder::prt::{bake_transfer, BakeOptions};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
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
}
