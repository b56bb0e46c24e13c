//! The WGSL sources, embedded at build time, and the include step that assembles a kernel.
//!
//! A line `// #include "shared/x.wgsl"` is replaced by that file's (assembled) text, once per
//! kernel: a file included a second time is skipped. The line being a comment keeps every file
//! readable on its own. `tests/gpu.rs` parses and validates every assembled kernel with naga.

/// Every WGSL file, by its path under `shaders/`.
pub const SOURCES: &[(&str, &str)] = &[
    (
        "ecms_step.wgsl",
        include_str!("../../shaders/ecms_step.wgsl"),
    ),
    ("dp_step.wgsl", include_str!("../../shaders/dp_step.wgsl")),
    (
        "shared/layout.wgsl",
        include_str!("../../shaders/shared/layout.wgsl"),
    ),
    (
        "shared/fixed.wgsl",
        include_str!("../../shaders/shared/fixed.wgsl"),
    ),
    (
        "shared/maps.wgsl",
        include_str!("../../shaders/shared/maps.wgsl"),
    ),
    (
        "shared/vehicle.wgsl",
        include_str!("../../shaders/shared/vehicle.wgsl"),
    ),
    (
        "shared/engine.wgsl",
        include_str!("../../shaders/shared/engine.wgsl"),
    ),
    (
        "shared/machine.wgsl",
        include_str!("../../shaders/shared/machine.wgsl"),
    ),
    (
        "shared/battery.wgsl",
        include_str!("../../shaders/shared/battery.wgsl"),
    ),
    (
        "shared/aging.wgsl",
        include_str!("../../shaders/shared/aging.wgsl"),
    ),
];

/// The kernels (files with an entry point), and the entry point of each.
pub const KERNELS: &[(&str, &str)] = &[
    ("ecms_step.wgsl", "ecms_step"),
    ("dp_step.wgsl", "dp_backward"),
    ("dp_step.wgsl", "dp_forward"),
];

/// The step kernel.
pub const ECMS_STEP: &str = "ecms_step.wgsl";

/// The DP kernel (the step kernel included whole, and the DP's two passes).
pub const DP_STEP: &str = "dp_step.wgsl";

const INCLUDE: &str = "// #include \"";

/// The text of one file under `shaders/`.
pub fn source(name: &str) -> Option<&'static str> {
    SOURCES.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

/// The kernel `name` with every include replaced; the error names the file and line of a bad
/// include.
pub fn assemble(name: &str) -> Result<String, String> {
    let mut out = String::new();
    let mut seen: Vec<String> = Vec::new();
    expand(name, &mut out, &mut seen, 0)?;
    Ok(out)
}

fn expand(
    name: &str,
    out: &mut String,
    seen: &mut Vec<String>,
    depth: usize,
) -> Result<(), String> {
    if depth > 16 {
        return Err(format!(
            "shaders/{name}: includes nested deeper than 16 (a cycle?)"
        ));
    }
    let text = source(name).ok_or_else(|| format!("shaders/{name}: no such shader"))?;
    seen.push(name.to_string());
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        match t.strip_prefix(INCLUDE) {
            Some(rest) => {
                let inc = rest
                    .strip_suffix('"')
                    .ok_or_else(|| format!("shaders/{name}:{}: malformed include '{t}'", i + 1))?;
                if source(inc).is_none() {
                    return Err(format!(
                        "shaders/{name}:{}: include of unknown file '{inc}'",
                        i + 1
                    ));
                }
                if seen.iter().any(|s| s == inc) {
                    continue;
                }
                out.push_str(&format!("// ---- begin {inc}\n"));
                expand(inc, out, seen, depth + 1)?;
                out.push_str(&format!("// ---- end {inc}\n"));
            }
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_assembles_with_every_shared_file_once() {
        let s = assemble(ECMS_STEP).unwrap();
        assert!(!s.contains(INCLUDE));
        for (name, _) in SOURCES.iter().filter(|(n, _)| n.starts_with("shared/")) {
            assert_eq!(
                s.matches(&format!("// ---- begin {name}\n")).count(),
                1,
                "{name}"
            );
        }
        assert!(s.contains("fn segment("));
    }

    #[test]
    fn unknown_kernel_is_an_error() {
        assert!(assemble("nope.wgsl")
            .unwrap_err()
            .contains("no such shader"));
    }
}
