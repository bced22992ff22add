//! Embeds the SeetaFace frontal face model that the `rustface` crate ships in its
//! package (model/seeta_fd_frontal_v1.0.bin) but does not embed itself. Found in
//! cargo's registry sources; `RUSTFACE_MODEL=path` overrides. Without it the runtime
//! reads the model from `FACEAGE_FACE_MODEL` at run time.
use std::path::PathBuf;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(faceage_seeta_embedded)");
    println!("cargo::rerun-if-env-changed=RUSTFACE_MODEL");
    if std::env::var_os("CARGO_FEATURE_AUTO_LANDMARKS").is_none() {
        return;
    }
    let name = "seeta_fd_frontal_v1.0.bin";
    let mut candidates: Vec<PathBuf> = std::env::var_os("RUSTFACE_MODEL").map(PathBuf::from).into_iter().collect();
    let cargo_home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")));
    if let Some(home) = cargo_home {
        if let Ok(registries) = std::fs::read_dir(home.join("registry/src")) {
            for reg in registries.flatten() {
                if let Ok(crates) = std::fs::read_dir(reg.path()) {
                    let mut found: Vec<PathBuf> = crates
                        .flatten()
                        .filter(|c| c.file_name().to_string_lossy().starts_with("rustface-"))
                        .map(|c| c.path().join("model").join(name))
                        .collect();
                    found.sort();
                    candidates.extend(found.into_iter().rev());
                }
            }
        }
    }
    let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("OUT_DIR")).join(name);
    if let Some(model) = candidates.into_iter().find(|p| p.is_file()) {
        println!("cargo::rerun-if-changed={}", model.display());
        std::fs::copy(&model, &out).expect("copy the SeetaFace model");
        println!("cargo::rustc-cfg=faceage_seeta_embedded");
    } else {
        println!("cargo::warning=rustface's {name} not found; set FACEAGE_FACE_MODEL at run time");
    }
}
