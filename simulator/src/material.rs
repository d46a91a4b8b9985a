//! Materials the simulator measures: the *true* BSDF behind a simulated scan.
//!
//! The descriptions, the analytic lobe and the presets live in the core
//! (`goniod::formats::material`), so goniod's truth metrics and the simulator evaluate the
//! same BSDF. This module adds only what the core may not do: read material files.

pub use goniod::bsdf::redirecting::RedirectingLobe;
pub use goniod::formats::material::{
    parse_spec, preset, preset_text, Material, MaterialError, MaterialSpec, WeightedSpec,
    PRESET_NAMES,
};
use std::path::Path;

/// Loads a material file: `.json`, `.toml` (a [`MaterialSpec`]) or `.xml` (LBNL). XML files a
/// spec names are resolved against the spec file's directory.
pub fn load(path: &Path) -> Result<Material, MaterialError> {
    let name = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let text = read(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    Material::from_text(&text, &ext, &name, &mut |rel: &str| {
        let p = base.join(rel);
        Ok((read(&p)?, p.display().to_string()))
    })
}

fn read(path: &Path) -> Result<String, MaterialError> {
    std::fs::read_to_string(path).map_err(|e| MaterialError::Io {
        path: path.display().to_string(),
        detail: e.to_string(),
    })
}

/// A preset name, or a path to a material file.
pub fn resolve(name_or_path: &str) -> Result<Material, MaterialError> {
    if preset_text(name_or_path).is_some() {
        preset(name_or_path)
    } else {
        load(Path::new(name_or_path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xml_materials_load_from_files_and_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("gonio-sim-xml-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("broken.xml");
        std::fs::write(&bad, "<WindowElement><Optical>").unwrap();
        let e = load(&bad).unwrap_err().to_string();
        assert!(e.contains("broken.xml"), "{e}");
        let spec = dir.join("m.json");
        std::fs::write(&spec, r#"{"type":"xml","path":"missing.xml"}"#).unwrap();
        let e = load(&spec).unwrap_err().to_string();
        assert!(e.contains("missing.xml"), "{e}");
        assert!(resolve("frosted-glass").is_ok());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
