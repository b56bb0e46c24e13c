//! Embeds the WGSL files (`shader::SOURCES`), assembles every kernel as src/gpu/shader.rs does
//! at run time (the same code, src/gpu/wgsl.rs), validates it with naga, and writes the bindings
//! each entry point uses (`shader::BINDINGS`), from which the bind group layouts are built. A
//! shader that does not parse or validate fails the build with naga's message naming it.
//!
//! The only pipeline-overridable constant, `WORKGROUP_SIZE`, is validated at its WGSL default
//! (64); the run-time value only sets the workgroup's size, which naga does not bound.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[allow(dead_code)]
mod wgsl {
    include!("src/gpu/wgsl.rs");
}

fn fail(msg: String) -> ! {
    eprintln!("error: {msg}");
    std::process::exit(1)
}

/// naga's own report (it starts with "error: " and shows the offending line of the kernel).
fn fail_naga(report: String) -> ! {
    eprintln!("{report}");
    std::process::exit(1)
}

/// Every `.wgsl` file under `dir`, as paths relative to `root` with `/` separators.
fn wgsl_files(root: &Path, dir: &Path, out: &mut Vec<String>) {
    let entries = std::fs::read_dir(dir)
        .unwrap_or_else(|e| fail(format!("{}: cannot list: {e}", dir.display())));
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            wgsl_files(root, &p, out);
        } else if p.extension().is_some_and(|x| x == "wgsl") {
            let rel = p.strip_prefix(root).unwrap_or(&p);
            let parts: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            out.push(parts.join("/"));
        }
    }
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it"));
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets it"));
    let shaders = manifest.join("shaders");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=src/gpu/wgsl.rs");
    println!("cargo:rerun-if-changed=shaders");

    let mut on_disk = Vec::new();
    wgsl_files(&shaders, &shaders, &mut on_disk);
    for f in &on_disk {
        if !wgsl::FILES.contains(&f.as_str()) {
            fail(format!(
                "shaders/{f} is not listed in FILES (src/gpu/wgsl.rs): list it or remove it"
            ));
        }
    }
    let mut texts: Vec<(&str, String)> = Vec::new();
    let mut sources = String::from("&[\n");
    for f in wgsl::FILES {
        let path = shaders.join(f);
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| fail(format!("shaders/{f}: cannot read: {e}")));
        writeln!(
            sources,
            "    ({f:?}, include_str!({:?})),",
            path.display().to_string()
        )
        .unwrap();
        texts.push((f, text));
    }
    sources.push_str("]\n");
    let source = |name: &str| -> Option<&str> {
        texts
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.as_str())
    };

    let mut bindings = String::from("&[\n");
    let mut checked: Vec<(&str, naga::Module, naga::valid::ModuleInfo)> = Vec::new();
    for (kernel, entry) in wgsl::KERNELS {
        if !checked.iter().any(|(k, _, _)| k == kernel) {
            let src = wgsl::assemble_from(kernel, &source).unwrap_or_else(|e| fail(e));
            let label = format!("shaders/{kernel} (assembled)");
            let module = naga::front::wgsl::parse_str(&src)
                .unwrap_or_else(|e| fail_naga(e.emit_to_string_with_path(&src, &label)));
            let info = naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::empty(),
            )
            .validate(&module)
            .unwrap_or_else(|e| fail_naga(e.emit_to_string_with_path(&src, &label)));
            checked.push((kernel, module, info));
        }
        let (_, module, info) = checked.iter().find(|(k, _, _)| k == kernel).unwrap();
        let index = module
            .entry_points
            .iter()
            .position(|e| e.name == *entry)
            .unwrap_or_else(|| fail(format!("shaders/{kernel}: no entry point {entry}")));
        let uses = info.get_entry_point(index);
        let mut list: Vec<(u32, String, String)> = Vec::new();
        for (h, var) in module.global_variables.iter() {
            let (Some(rb), false) = (&var.binding, uses[h].is_empty()) else {
                continue;
            };
            let name = var.name.clone().unwrap_or_default();
            if rb.group != 0 {
                fail(format!(
                    "shaders/{kernel}: {name} is in group {}, not 0",
                    rb.group
                ));
            }
            let kind = match var.space {
                naga::AddressSpace::Uniform => "BindingKind::Uniform".to_string(),
                naga::AddressSpace::Storage { access } => format!(
                    "BindingKind::Storage {{ read_only: {} }}",
                    !access.contains(naga::StorageAccess::STORE)
                ),
                other => fail(format!(
                    "shaders/{kernel}: {name} is a {other:?} binding: only buffers are supported"
                )),
            };
            list.push((rb.binding, name, kind));
        }
        list.sort();
        writeln!(bindings, "    ({entry:?}, &[").unwrap();
        for (b, name, kind) in list {
            writeln!(
                bindings,
                "        Binding {{ binding: {b}, name: {name:?}, kind: {kind} }},"
            )
            .unwrap();
        }
        bindings.push_str("    ]),\n");
    }
    bindings.push_str("]\n");
    for (file, text) in [
        ("wgsl_sources.rs", &sources),
        ("wgsl_bindings.rs", &bindings),
    ] {
        std::fs::write(out_dir.join(file), text).unwrap_or_else(|e| {
            fail(format!(
                "{}: cannot write: {e}",
                out_dir.join(file).display()
            ))
        });
    }
}
