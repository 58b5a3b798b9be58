//! The house rules ARCHITECTURE.md states, checked on the source tree itself: no module
//! imports one above it in the layer order, hw-sim never imports pptof, no source file
//! grows past 600 lines without saying why at its top, every relative link in the docs
//! resolves inside the repository, and the systemd unit's documentation is installed by the
//! README's install steps.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Every `.rs` file below `dir`, sorted.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The layer order of ARCHITECTURE.md, lowest first: a module may import its own layer's
/// module and any module of a lower layer, never one of a higher layer. Modules are named
/// by their folder under `src/`, or folder::file where a folder's files sit in different
/// layers (io, socket).
const LAYERS: &[&[&str]] = &[
    &["io::whole"],
    &["socket::wire", "io::npy", "io::depth_png", "io::ply"],
    &["device"],
    &["acquisition"],
    &["depth"],
    &["stage"],
    &["io::recording"],
    &["daemon"],
    &["socket::client"],
    &["study"],
    &["cli"],
];

/// The layer of a module path such as `depth::ml` or `socket::wire` (None: not a module
/// of the crate, e.g. `crate::Foo`).
fn layer_of(path: &[&str]) -> Option<(usize, String)> {
    let first = *path.first()?;
    let name = match first {
        "io" | "socket" => format!("{first}::{}", path.get(1)?),
        _ => first.to_string(),
    };
    LAYERS
        .iter()
        .position(|l| l.contains(&name.as_str()))
        .map(|i| (i, name))
}

/// The module a file under `src/` belongs to, as `layer_of` names it.
fn module_of_file(rel: &Path) -> Vec<String> {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|c| c.to_string_lossy().trim_end_matches(".rs").to_string())
        .collect();
    if parts.last().is_some_and(|p| p == "mod") {
        parts.pop();
    }
    parts
}

/// The `crate::a::b` paths a file names, with their line numbers.
fn crate_paths(text: &str) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        let mut rest = code;
        while let Some(k) = rest.find("crate::") {
            let before = rest[..k].chars().last();
            let tail = &rest[k + "crate::".len()..];
            rest = tail;
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
                continue;
            }
            let segs: Vec<String> = tail
                .split("::")
                .map(|s| {
                    s.chars()
                        .take_while(|c| c.is_alphanumeric() || *c == '_')
                        .collect::<String>()
                })
                .take_while(|s| !s.is_empty())
                .collect();
            if !segs.is_empty() {
                out.push((i + 1, segs));
            }
        }
    }
    out
}

#[test]
fn no_module_imports_one_above_it() {
    let src = root().join("src");
    let mut upward = Vec::new();
    let mut checked = 0;
    for f in rust_files(&src) {
        let rel = f.strip_prefix(&src).unwrap();
        // The crate root and the folder roots of io/ and socket/ only declare modules.
        let roots = ["lib.rs", "io/mod.rs", "socket/mod.rs"].map(Path::new);
        if rel.starts_with("bin") || roots.contains(&rel) {
            continue;
        }
        let module = module_of_file(rel);
        let m: Vec<&str> = module.iter().map(String::as_str).collect();
        let (mine, my_name) = layer_of(&m)
            .unwrap_or_else(|| panic!("{}: in no layer of ARCHITECTURE.md", rel.display()));
        let text = std::fs::read_to_string(&f).unwrap();
        for (line, path) in crate_paths(&text) {
            let p: Vec<&str> = path.iter().map(String::as_str).collect();
            let Some((theirs, their_name)) = layer_of(&p) else {
                continue;
            };
            checked += 1;
            if theirs > mine || (theirs == mine && their_name != my_name) {
                upward.push(format!(
                    "{}:{line}: {my_name} imports crate::{}",
                    rel.display(),
                    path.join("::")
                ));
            }
        }
        // Doc examples are compiled as users write them (`pptof::`); the code is not.
        let code_says_pptof = text
            .lines()
            .any(|l| !l.trim_start().starts_with("//") && l.contains("pptof::"));
        assert!(
            !code_says_pptof,
            "{}: the library names itself `crate::`, not `pptof::`",
            rel.display()
        );
    }
    assert!(
        checked > 100,
        "only {checked} crate paths found: is the parser right?"
    );
    assert!(
        upward.is_empty(),
        "imports that run upward:\n{}",
        upward.join("\n")
    );
}

#[test]
fn the_layer_check_finds_an_upward_import() {
    // The parser on the shapes the source uses, so the test above cannot pass by finding nothing.
    let text = "use crate::daemon::state::Status;\n    let x = crate::stage::clock::now_ns(); // crate::cli\n";
    let paths = crate_paths(text);
    assert_eq!(
        paths,
        vec![
            (1, vec!["daemon".into(), "state".into(), "Status".into()]),
            (2, vec!["stage".into(), "clock".into(), "now_ns".into()]),
        ]
    );
    let stage = layer_of(&["stage"]).unwrap().0;
    let daemon = layer_of(&["daemon", "state"]).unwrap().0;
    assert!(daemon > stage);
    assert_eq!(layer_of(&["socket", "wire"]).unwrap().0, 1);
    assert_eq!(layer_of(&["io", "whole"]).unwrap().0, 0);
    assert!(layer_of(&["socket", "client"]).unwrap().0 > daemon);
}

#[test]
fn hw_sim_never_imports_pptof() {
    let sim = root().join("hw-sim");
    for manifest in ["Cargo.toml", "royale/Cargo.toml"] {
        let text = std::fs::read_to_string(sim.join(manifest)).unwrap();
        assert!(
            !text.lines().any(|l| l.trim_start().starts_with("pptof")),
            "hw-sim/{manifest} depends on pptof"
        );
    }
    for f in rust_files(&sim.join("src"))
        .into_iter()
        .chain(rust_files(&sim.join("royale/src")))
    {
        let text = std::fs::read_to_string(&f).unwrap();
        assert!(
            !text.contains("pptof::"),
            "{} names the pptof crate",
            f.display()
        );
    }
}

/// Lines past which a source file must say at its top why it is that long.
const MAX_LINES: usize = 600;

#[test]
fn long_files_say_why_at_their_top() {
    let mut long = Vec::new();
    for dir in ["src", "hw-sim/src", "hw-sim/royale/src", "tests"] {
        for f in rust_files(&root().join(dir)) {
            let text = std::fs::read_to_string(&f).unwrap();
            let n = text.lines().count();
            let head: Vec<&str> = text.lines().take_while(|l| l.starts_with("//")).collect();
            if n > MAX_LINES && !head.iter().any(|l| l.starts_with("//! Length:")) {
                long.push(format!("{} ({n} lines)", f.display()));
            }
        }
    }
    assert!(
        long.is_empty(),
        "files over {MAX_LINES} lines without a `//! Length:` line in their module comment:\n{}",
        long.join("\n")
    );
}

/// The markdown files a clone's reader follows links in.
fn docs() -> Vec<PathBuf> {
    let mut v = vec![root().join("README.md"), root().join("ARCHITECTURE.md")];
    let mut more: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    more.sort();
    v.extend(more);
    v
}

/// The targets of inline links `[text](target)` in markdown text, outside code spans.
fn link_targets(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_fence = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            in_fence = !in_fence;
            continue;
        }
        if in_fence {
            continue;
        }
        // Drop code spans, whose brackets are not links.
        let mut plain = String::new();
        for (k, part) in line.split('`').enumerate() {
            if k % 2 == 0 {
                plain.push_str(part);
            }
        }
        let mut rest = plain.as_str();
        while let Some(k) = rest.find("](") {
            let tail = &rest[k + 2..];
            let Some(end) = tail.find(')') else { break };
            out.push(tail[..end].trim().to_string());
            rest = &tail[end..];
        }
    }
    out
}

#[test]
fn every_relative_link_in_the_docs_resolves_in_the_repository() {
    let top = root().canonicalize().unwrap();
    let mut broken = Vec::new();
    let mut seen = 0;
    for doc in docs() {
        let text =
            std::fs::read_to_string(&doc).unwrap_or_else(|e| panic!("{}: {e}", doc.display()));
        for target in link_targets(&text) {
            if target.contains("://") || target.starts_with('#') || target.starts_with("mailto:") {
                continue;
            }
            seen += 1;
            let file = target.split('#').next().unwrap();
            let resolved = doc.parent().unwrap().join(file);
            match resolved.canonicalize() {
                Ok(p) if p.starts_with(&top) => {}
                Ok(p) => broken.push(format!(
                    "{}: {target} leaves the repository ({})",
                    doc.display(),
                    p.display()
                )),
                Err(_) => broken.push(format!("{}: {target} does not exist", doc.display())),
            }
        }
        for (i, line) in text.lines().enumerate() {
            assert!(
                !line.contains("shared/"),
                "{}:{}: names shared/, which a clone does not have",
                doc.display(),
                i + 1
            );
        }
    }
    assert!(
        seen > 20,
        "only {seen} relative links found: is the parser right?"
    );
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}

#[test]
fn the_link_parser_finds_links_and_skips_code() {
    let t =
        "see [a](docs/a.md) and `[b](no.md)`\n```\n[c](no.md)\n```\n[d](x.md#part) [e](https://x)";
    assert_eq!(
        link_targets(t),
        vec!["docs/a.md", "x.md#part", "https://x"]
            .into_iter()
            .map(String::from)
            .collect::<Vec<_>>()
    );
}

#[test]
fn the_units_documentation_is_installed_by_the_readme() {
    let unit = std::fs::read_to_string(root().join("systemd/pptofd.service")).unwrap();
    let readme = std::fs::read_to_string(root().join("README.md")).unwrap();
    let docs: BTreeSet<&str> = unit
        .lines()
        .filter_map(|l| l.strip_prefix("Documentation="))
        .flat_map(|l| l.split_whitespace())
        .collect();
    assert!(!docs.is_empty(), "the unit names no documentation");
    for d in docs {
        let path = d
            .strip_prefix("file://")
            .unwrap_or_else(|| panic!("Documentation={d}: only file:// pages are installed"));
        let (dir, name) = path.rsplit_once('/').unwrap();
        assert!(
            root().join(name).exists() || root().join("docs").join(name).exists(),
            "Documentation={d}: the repository has no {name} to install"
        );
        assert!(
            readme
                .lines()
                .any(|l| l.contains(dir) && l.contains(name) && l.contains("install")),
            "Documentation={d}: no install line of the README puts {name} into {dir}"
        );
    }
}
