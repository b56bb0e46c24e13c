//! The WGSL sources, embedded at build time, and the include step that assembles a kernel.
//!
//! A line `// #include "shared/x.wgsl"` is replaced by that file's (assembled) text, once per
//! kernel: a file included a second time is skipped. The line being a comment keeps every file
//! readable on its own. build.rs assembles every kernel with the same code (src/gpu/wgsl.rs),
//! validates it with naga (a shader error fails the build, naming the shader) and reflects the
//! bindings each entry point uses (`BINDINGS`); `tests/gpu.rs` checks the struct layouts.

include!("wgsl.rs");

/// Every WGSL file, by its path under `shaders/` (`FILES`, embedded by build.rs).
pub const SOURCES: &[(&str, &str)] = include!(concat!(env!("OUT_DIR"), "/wgsl_sources.rs"));

/// How an entry point uses a binding of group 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BindingKind {
    Uniform,
    Storage { read_only: bool },
}

/// One binding of group 0 an entry point uses: its number, its WGSL variable, its kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Binding {
    pub binding: u32,
    pub name: &'static str,
    pub kind: BindingKind,
}

/// The bindings each entry point of `KERNELS` uses, by binding number, as naga reflects them
/// from the assembled kernel at build time.
pub const BINDINGS: &[(&str, &[Binding])] = include!(concat!(env!("OUT_DIR"), "/wgsl_bindings.rs"));

/// The bindings entry point `entry` uses.
pub fn bindings(entry: &str) -> Option<&'static [Binding]> {
    BINDINGS.iter().find(|(e, _)| *e == entry).map(|(_, b)| *b)
}

/// The text of one file under `shaders/`.
pub fn source(name: &str) -> Option<&'static str> {
    SOURCES.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}

/// The kernel `name` with every include replaced; the error names the file and line of a bad
/// include.
pub fn assemble(name: &str) -> Result<String, String> {
    assemble_from(name, &source)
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
    fn every_file_is_embedded_and_every_entry_reflected() {
        let names: Vec<&str> = SOURCES.iter().map(|(n, _)| *n).collect();
        let listed: Vec<&str> = FILES.iter().chain(GENERATED).copied().collect();
        assert_eq!(names, listed);
        for (_, entry) in KERNELS {
            let b = bindings(entry).unwrap_or_else(|| panic!("{entry}: no bindings"));
            // Each entry reads the tables and the parameters, in binding order.
            assert!(b.windows(2).all(|w| w[0].binding < w[1].binding), "{entry}");
            for name in ["tables", "params", "chunk"] {
                assert!(b.iter().any(|x| x.name == name), "{entry}: {name}");
            }
        }
        let ecms = bindings("ecms_step").unwrap();
        let accum = ecms.iter().find(|b| b.name == "accum").unwrap();
        assert_eq!(accum.kind, BindingKind::Storage { read_only: false });
        let chunk = ecms.iter().find(|b| b.name == "chunk").unwrap();
        assert_eq!(chunk.kind, BindingKind::Uniform);
    }

    #[test]
    fn unknown_kernel_is_an_error() {
        assert!(assemble("nope.wgsl")
            .unwrap_err()
            .contains("no such shader"));
    }

    /// An include cycle is no error (a file included again is skipped); a chain nested past the
    /// limit is, and the message names the chain, not a cycle.
    #[test]
    fn include_cycles_are_skipped_and_deep_chains_named() {
        let files: Vec<(String, String)> = (0..20)
            .map(|i| {
                (
                    format!("f{i}.wgsl"),
                    format!("// #include \"f{}.wgsl\"\nx{i}\n", i + 1),
                )
            })
            .collect();
        let source = |n: &str| -> Option<&str> {
            match n {
                "a.wgsl" => Some("// #include \"b.wgsl\"\na\n"),
                "b.wgsl" => Some("// #include \"a.wgsl\"\nb\n"),
                "f20.wgsl" => Some("end\n"),
                _ => files.iter().find(|(f, _)| f == n).map(|(_, t)| t.as_str()),
            }
        };
        let s = assemble_from("a.wgsl", &source).unwrap();
        assert_eq!(
            s.matches("\nb\n").count() + s.matches("\na\n").count(),
            2,
            "{s}"
        );
        let e = assemble_from("f0.wgsl", &source).unwrap_err();
        assert!(e.contains("nested more than 16 deep"), "{e}");
        assert!(e.contains("f0.wgsl includes f1.wgsl includes"), "{e}");
        assert!(!e.contains("cycle"), "{e}");
        // Sixteen levels under the kernel are allowed.
        assert!(assemble_from("f4.wgsl", &source).is_ok());
    }
}
