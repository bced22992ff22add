//! Where MoMo-PRT's error against full PRT sits (issue #3), on the eval-prt faces:
//! `prt_locate locate MODEL REFERENCE_CACHE [faces_per_distance]` reads the reference
//! bakes `eval-prt --reference-cache` left (same seed, 1024 rays) and prints, per model
//! region, its share of the frontal-render pixels and of the pixel-wise squared ambient
//! / shadow error, and the worst vertices;
//! `prt_locate sweep MODEL VERTEX COMPONENT [rays] [half_range] [steps]` bakes the mesh
//! along one shape coefficient and prints the vertex's ambient transfer against the
//! maps' prediction; `prt_locate check MODEL REFERENCE_CACHE` re-bakes the cached mean
//! face reference and says whether the bake still gives the same bits.

use faceage::prt::{shade, transfer};
use faceage::render::{rasterize, ShLight};
use faceage_builder::prt::checkpoint;
use faceage_builder::prt::eval::{framing_camera, random_direction, side_light, white};
use faceage_builder::prt::momo::LightMesh;
use faceage_builder::prt::{face_instance, shape_instance, BakeOptions};
use faceage_formats::model::Model;
use std::path::Path;

const REFERENCE_SEED: u64 = 0x5245_4652;

fn load(path: &str) -> Model {
    faceage_formats::container::load_model(Path::new(path)).expect("model")
}

/// ICT materials (first and last vertex) of the neutral mesh's `usemtl` groups.
const ICT_MATERIALS: [(&str, usize, usize); 12] = [
    ("face", 0, 9408),
    ("back_head", 9409, 14061),
    ("gums_tongue", 14062, 17038),
    ("teeth", 17039, 21450),
    ("sclera_l", 21451, 22220),
    ("iris_l", 22221, 23020),
    ("sclera_r", 23021, 23790),
    ("iris_r", 23791, 24590),
    ("lacrimal", 24591, 24998),
    ("eye_blend", 24999, 25046),
    ("eye_occlusion", 25047, 25350),
    ("eyelashes", 25351, 26718),
];

/// The ICT material of each vertex on the ICT mesh; on another mesh, the model's last
/// region holding the vertex ("other" for none).
fn submesh_of(model: &Model) -> (Vec<String>, Vec<usize>) {
    let nv = model.mesh.vertex_count as usize;
    if nv != ICT_MATERIALS[ICT_MATERIALS.len() - 1].2 + 1 {
        let regions = &model.mesh.regions;
        let mut of = vec![regions.len(); nv];
        for (r, region) in regions.iter().enumerate() {
            region.vertices.iter().filter(|&&v| (v as usize) < nv).for_each(|&v| of[v as usize] = r);
        }
        let names = regions.iter().map(|r| r.name.clone()).collect();
        return (names, of);
    }
    let names = ICT_MATERIALS.iter().map(|m| m.0.to_string()).collect();
    let of = (0..model.mesh.vertex_count as usize)
        .map(|v| ICT_MATERIALS.iter().position(|m| (m.1..=m.2).contains(&v)).unwrap_or(ICT_MATERIALS.len()))
        .collect();
    (names, of)
}

fn locate(args: &[String]) {
    let model = load(&args[2]);
    let cache = Path::new(&args[3]);
    let fpd: usize = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(10);
    let prt = model.prt.as_ref().expect("PRT section");
    let ks = prt.shape_components as usize;
    let tri = &model.mesh.triangles;
    let nv = model.mesh.vertex_count as usize;
    let (names, of) = submesh_of(&model);
    let lights = [ShLight::ambient([1.0; 3]), side_light()];
    let whites = lights.map(|l| white(&l));
    let mean = shape_instance(&model.shape, &[]).expect("mean");
    let camera = framing_camera(&mean, 256, 0.0);
    let light = LightMesh::new(&mean, tri, &model.mesh.transparent_vertices()).expect("light mesh");
    let reference = BakeOptions { rays_per_vertex: 1024, seed: 1 ^ REFERENCE_SEED };
    // Per light: squared error per region (pixels), pixel counts per region, per-vertex
    // summed squared error, per-vertex pixel weight.
    let nr = names.len() + 1;
    let mut pix_err = [vec![0.0f64; nr], vec![0.0f64; nr]];
    let mut pix_count = vec![0.0f64; nr];
    let mut vert_err = [vec![0.0f64; nv], vec![0.0f64; nv]];
    let mut vert_pix = vec![0.0f64; nv];
    let mut vert_pix_err = vec![0.0f64; nv];
    let mut faces = 0usize;
    for di in 0..5 {
        let distance = di as f32 * 0.5;
        for f in 0..fpd {
            let theta = random_direction(ks, 1, (di * fpd + f) as u64, distance);
            let positions = face_instance(&model.shape, None, &theta, &[]).expect("face");
            let path = cache.join(format!("face-{di}-{f}.prtck"));
            let fp = checkpoint::fingerprint(&positions, light.occluders(), reference.rays_per_vertex, reference.seed);
            let Some(mut full) = checkpoint::read(&path, fp, nv).expect("read") else {
                eprintln!("no reference {}", path.display());
                continue;
            };
            faces += 1;
            light.fill(&mut full);
            let momo = transfer(prt, &theta).expect("transfer");
            let screen = camera.project_all(&positions);
            let raster = rasterize(&screen, tri, camera.width, camera.height, true);
            for (l, light) in lights.iter().enumerate() {
                let (a, b) = (shade(&momo, light), shade(&full, light));
                let w = whites[l] as f32;
                let d: Vec<[f32; 3]> =
                    a.iter().zip(&b).map(|(x, y)| [(x[0] - y[0]) / w, (x[1] - y[1]) / w, (x[2] - y[2]) / w]).collect();
                for v in 0..nv {
                    vert_err[l][v] += d[v].iter().map(|e| (*e as f64).powi(2)).sum::<f64>() / 3.0;
                }
                for i in 0..raster.triangle.len() {
                    if let Some(e) = raster.interpolate(i, tri, &d) {
                        let t = tri[raster.triangle[i] as usize];
                        let r = of[t[0] as usize].min(nr - 1);
                        let e2 = e.iter().map(|e| (*e as f64).powi(2)).sum::<f64>() / 3.0;
                        pix_err[l][r] += e2;
                        if l == 0 {
                            pix_count[r] += 1.0;
                            for (c, &bw) in t.iter().zip(&raster.bary[i]) {
                                vert_pix[*c as usize] += bw as f64;
                                vert_pix_err[*c as usize] += bw as f64 * e2;
                            }
                        }
                    }
                }
            }
        }
    }
    let total_pix: f64 = pix_count.iter().sum();
    println!(
        "{faces} faces, 0–2σ; pixel RMS ambient {:.4} %, shadow {:.4} % (pooled over pixels)",
        100.0 * (pix_err[0].iter().sum::<f64>() / total_pix).sqrt(),
        100.0 * (pix_err[1].iter().sum::<f64>() / total_pix).sqrt()
    );
    println!(
        "{:<14} {:>7} {:>8} {:>9} {:>9} {:>9} {:>9}",
        "submesh", "verts", "pix%", "amb_err%", "shd_err%", "amb_rms%", "vtx_rms%"
    );
    let te = [pix_err[0].iter().sum::<f64>(), pix_err[1].iter().sum::<f64>()];
    for r in 0..nr {
        let count = of.iter().filter(|&&o| o.min(nr - 1) == r).count();
        let vrms: f64 = (0..nv).filter(|&v| of[v].min(nr - 1) == r).map(|v| vert_err[0][v]).sum::<f64>()
            / (count.max(1) * faces.max(1)) as f64;
        println!(
            "{:<14} {:>7} {:>8.2} {:>9.2} {:>9.2} {:>9.4} {:>9.4}",
            names.get(r).map(String::as_str).unwrap_or("other"),
            count,
            100.0 * pix_count[r] / total_pix,
            100.0 * pix_err[0][r] / te[0],
            100.0 * pix_err[1][r] / te[1],
            100.0 * (pix_err[0][r] / pix_count[r].max(1.0)).sqrt(),
            100.0 * vrms.sqrt()
        );
    }
    // Vertices ranked by their share of the pixel error (barycentric attribution).
    let mut order: Vec<usize> = (0..nv).collect();
    order.sort_by(|&a, &b| vert_pix_err[b].total_cmp(&vert_pix_err[a]));
    let total: f64 = vert_pix_err.iter().sum();
    let visible = vert_pix.iter().filter(|&&w| w > 0.0).count();
    let mut cum = 0.0;
    for (rank, &v) in order.iter().enumerate() {
        cum += vert_pix_err[v];
        if [9, 49, 99, 266, 999, 2670].contains(&rank) {
            println!(
                "top {:>5} vertices ({:.2} % of {visible} visible): {:.1} % of the pixel ambient error",
                rank + 1,
                100.0 * (rank + 1) as f64 / visible as f64,
                100.0 * cum / total
            );
        }
    }
    println!("worst vertices (ambient, by pixel share):");
    println!(
        "{:>6} {:<12} {:>8} {:>8} {:>9}  position (mean face)",
        "vertex", "submesh", "pixels", "share%", "vtx_rms%"
    );
    for &v in order.iter().take(40) {
        let p = mean[v];
        println!(
            "{v:>6} {:<12} {:>8.1} {:>8.3} {:>9.3}  [{:.2}, {:.2}, {:.2}]",
            names.get(of[v]).map(String::as_str).unwrap_or("other"),
            vert_pix[v] / faces as f64,
            100.0 * vert_pix_err[v] / total,
            100.0 * (vert_err[0][v] / faces as f64).sqrt(),
            p[0],
            p[1],
            p[2]
        );
    }
}

fn sweep(args: &[String]) {
    let model = load(&args[2]);
    let vs: Vec<usize> = args[3].split(',').map(|s| s.parse().expect("vertex")).collect();
    let c: usize = args[4].parse().expect("component");
    let rays: usize = args.get(5).and_then(|s| s.parse().ok()).unwrap_or(1024);
    let half: f32 = args.get(6).and_then(|s| s.parse().ok()).unwrap_or(2.0);
    let steps: usize = args.get(7).and_then(|s| s.parse().ok()).unwrap_or(16);
    let prt = model.prt.as_ref().expect("PRT section");
    let ks = prt.shape_components as usize;
    let tri = &model.mesh.triangles;
    let ambient = ShLight::ambient([1.0; 3]);
    let mean = shape_instance(&model.shape, &[]).expect("mean");
    let light = LightMesh::new(&mean, tri, &model.mesh.transparent_vertices()).expect("light mesh");
    println!("theta, then per vertex {vs:?}: full PRT ambient, MoMo ambient");
    for s in 0..=steps {
        let t = -half + 2.0 * half * s as f32 / steps as f32;
        let mut theta = vec![0.0f32; ks];
        theta[c] = t;
        let positions = face_instance(&model.shape, None, &theta, &[]).expect("face");
        let full = light
            .bake(&positions, &BakeOptions { rays_per_vertex: rays, seed: 1 ^ REFERENCE_SEED }, None)
            .expect("bake");
        let momo = transfer(prt, &theta).expect("transfer");
        let mut line = format!("{t:>7.3}");
        for &v in &vs {
            let (a, b) = (shade(&full[v..v + 1], &ambient)[0][0], shade(&momo[v..v + 1], &ambient)[0][0]);
            line += &format!("  {a:>7.4} {b:>7.4}");
        }
        println!("{line}");
    }
}

/// `check MODEL CACHE`: re-bakes the mean face's reference and compares it with the cached
/// one (a bake that changed under the cache would make its numbers incomparable).
fn check(args: &[String]) {
    let model = load(&args[2]);
    let tri = &model.mesh.triangles;
    let mean = shape_instance(&model.shape, &[]).expect("mean");
    let light = LightMesh::new(&mean, tri, &model.mesh.transparent_vertices()).expect("light mesh");
    let o = BakeOptions { rays_per_vertex: 1024, seed: 1 ^ REFERENCE_SEED };
    let fp = checkpoint::fingerprint(&mean, light.occluders(), o.rays_per_vertex, o.seed);
    let path = Path::new(&args[3]).join("noise-reference-a.prtck");
    let cached = checkpoint::read(&path, fp, mean.len()).expect("read").expect("no matching cache file");
    let fresh = faceage_builder::prt::bake_transfer(&mean, light.occluders(), &o, None).expect("bake");
    let diff =
        cached.iter().zip(&fresh).flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs())).fold(0.0, f32::max);
    let same = cached.iter().zip(&fresh).filter(|(a, b)| a == b).count();
    println!("max |cached − fresh| {diff:e}; {same} of {} vertices bit-identical", mean.len());
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    match args.get(1).map(String::as_str) {
        Some("locate") => locate(&args),
        Some("sweep") => sweep(&args),
        Some("check") => check(&args),
        _ => {
            eprintln!("usage: prt_locate locate MODEL CACHE [fpd] | sweep MODEL VERTEX COMPONENT [rays] [half] [steps]")
        }
    }
}
