//! Same scans, same options → byte-identical model files, whatever the thread count
//! (rayon's work stealing must not change any floating-point summation order).

use faceage_builder::build::{build_model, BuildOptions};
use faceage_builder::donors::DonorOptions;
use faceage_builder::phantom::population::train_test_phantom;
use faceage_builder::prt::delight::DelightOptions;
use faceage_builder::wrinkles::propagation::WindowOptions;
use faceage_builder::wrinkles::WrinkleOptions;
use faceage_formats::container::save_model;
use faceage_formats::scan::ScanFolder;

fn build_bytes(folder: &ScanFolder, dir: &std::path::Path, name: &str) -> Vec<u8> {
    let options = BuildOptions {
        texture_size: Some(64),
        // Twelve scans leave some age windows empty.
        wrinkles: Some(WrinkleOptions {
            windows: WindowOptions { allow_gaps: true, ..WindowOptions::default() },
            ..WrinkleOptions::default()
        }),
        donors: Some(DonorOptions { count: 3, size: 64, ..DonorOptions::default() }),
        delight: Some(DelightOptions { rays_per_vertex: 4, ..DelightOptions::default() }),
        ..BuildOptions::default()
    };
    let (model, _) = build_model(folder, &options).expect("build");
    let path = dir.join(name);
    save_model(&model, &path).expect("save");
    std::fs::read(&path).expect("read back")
}

#[test]
fn same_scans_same_model_bytes_at_any_thread_count() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (folder, _) = train_test_phantom(&dir.path().join("scans"), 12, 0, 5, 96, 2).expect("phantom");
    let a = build_bytes(&folder, dir.path(), "a.faceage");
    let b = build_bytes(&folder, dir.path(), "b.faceage");
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("pool");
    let c = one.install(|| build_bytes(&folder, dir.path(), "c.faceage"));
    let first_difference = |x: &[u8], y: &[u8]| x.iter().zip(y).position(|(p, q)| p != q);
    assert_eq!(a.len(), b.len(), "two builds: file sizes differ");
    assert_eq!(first_difference(&a, &b), None, "two builds differ");
    assert_eq!(a.len(), c.len(), "default vs 1 thread: file sizes differ");
    assert_eq!(first_difference(&a, &c), None, "default vs 1 thread differ");
}
