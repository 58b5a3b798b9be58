//! The house rules ARCHITECTURE.md states, checked on the source tree itself: each crate
//! depends only on the crates below it, no module imports one above it in the layer order, no new cycle between the files of a folder,
//! hw-sim never imports pptof, only the named modules reach the simulator, every folder
//! says what it may import, no source file grows past 600 lines (and no function past 150)
//! without saying why at its top, every relative link in the docs resolves inside the
//! repository, and the systemd unit's documentation is installed by the README's install
//! steps.
//!
//! Length: the rules share their parsers (the module of a file, the paths it names), so
//! they stay in one file rather than one per rule.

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
/// layers (io).
const LAYERS: &[&[&str]] = &[
    &["io::whole"],
    &["io::npy", "io::depth_png", "io::ply"],
    &["device"],
    &["acquisition"],
    &["depth"],
    &["stage"],
    &["io::recording"],
    &["daemon"],
    &["study"],
    &["cli"],
];

/// The layer of a module path such as `depth::ml` or `io::npy` (None: not a module
/// of the crate, e.g. `crate::Foo`).
fn layer_of(path: &[&str]) -> Option<(usize, String)> {
    let first = *path.first()?;
    let name = match first {
        "io" => format!("{first}::{}", path.get(1)?),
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

/// The crate paths a file at module `module` names, with their line numbers: each
/// `crate::a::b`, each `super::a` resolved from `module` (`super::super::` climbing
/// twice), and every path inside a group, `use crate::{a::x, b::{y, z}}` over as many
/// lines as it takes. `module` is the file's module path under `src/` (`["daemon",
/// "server"]`; a folder's `mod.rs` is the folder's). Comments are left out. An inline
/// module's `super::` (a file's `mod tests`) is read as the file's, which names the file's
/// folder: the same layer, so it passes as it should.
fn crate_paths(text: &str, module: &[String]) -> Vec<(usize, Vec<String>)> {
    // The code without its comments, one line per line.
    let code: Vec<&str> = text
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect();
    let joined = code.join("\n");
    let line_of = |at: usize| joined[..at].matches('\n').count() + 1;
    let bytes = joined.as_bytes();
    let ident = |c: u8| c.is_ascii_alphanumeric() || c == b'_';
    let mut out = Vec::new();
    let mut k = 0;
    while k < bytes.len() {
        let rest = &bytes[k..];
        let starts = k == 0 || !ident(bytes[k - 1]);
        let (base, skip) = if starts && rest.starts_with(b"crate::") {
            (Some(Vec::new()), "crate::".len())
        } else if starts && rest.starts_with(b"super::") {
            // Climb once per `super::`.
            let mut climbs = 0;
            let mut t = rest;
            while let Some(r) = t.strip_prefix(b"super::") {
                climbs += 1;
                t = r;
            }
            let base = module
                .len()
                .checked_sub(climbs)
                .map(|n| module[..n].to_vec());
            (base, rest.len() - t.len())
        } else {
            k += 1;
            continue;
        };
        let Some(base) = base else {
            // `super::` above the crate root: not a path of this crate's modules.
            k += skip;
            continue;
        };
        let (paths, used) = path_tree(&joined[k + skip..]);
        for (p, at) in paths {
            let mut full = base.clone();
            full.extend(p);
            if !full.is_empty() {
                out.push((line_of(k + skip + at), full));
            }
        }
        k += skip + used.max(1);
    }
    out
}

/// The paths of a use tree at the start of `s` (`a::b`, `a::{b, c::d}`, `{a, b}`),
/// each as its segments with the offset its last item starts at, and how many bytes it
/// took. `self` inside a group names the group's own path; `*` and `self` add no segment.
fn path_tree(s: &str) -> (Vec<(Vec<String>, usize)>, usize) {
    let b = s.as_bytes();
    let mut k = 0;
    let mut segs = Vec::new();
    loop {
        while k < b.len() && b[k].is_ascii_whitespace() {
            k += 1;
        }
        if k < b.len() && b[k] == b'{' {
            // A group: its items, each a tree, separated by commas, to the closing brace.
            k += 1;
            let mut all = Vec::new();
            loop {
                while k < b.len() && (b[k].is_ascii_whitespace() || b[k] == b',') {
                    k += 1;
                }
                if k >= b.len() || b[k] == b'}' {
                    k += 1;
                    break;
                }
                let (inner, used) = path_tree(&s[k..]);
                for (p, at) in inner {
                    let mut full = segs.clone();
                    full.extend(p);
                    all.push((full, k + at));
                }
                k += used.max(1);
            }
            return (all, k);
        }
        let start = k;
        while k < b.len() && (b[k].is_ascii_alphanumeric() || b[k] == b'_') {
            k += 1;
        }
        let seg = &s[start..k];
        if !seg.is_empty() && seg != "self" {
            segs.push(seg.to_string());
        }
        if s[k..].starts_with("::") {
            k += 2;
            continue;
        }
        if seg.is_empty() && k < b.len() && b[k] == b'*' {
            k += 1;
        }
        return (vec![(segs, 0)], k);
    }
}

/// The imports of module `my` (a file's module path) that run upward in the layer order,
/// as `line: my imports crate::path`, from the file's text.
fn upward_imports(my: &[String], text: &str) -> Vec<String> {
    let m: Vec<&str> = my.iter().map(String::as_str).collect();
    let Some((mine, my_name)) = layer_of(&m) else {
        return vec![format!("{}: in no layer of ARCHITECTURE.md", my.join("::"))];
    };
    let mut upward = Vec::new();
    for (line, path) in crate_paths(text, my) {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        let Some((theirs, their_name)) = layer_of(&p) else {
            continue;
        };
        if theirs > mine || (theirs == mine && their_name != my_name) {
            upward.push(format!(
                "{line}: {my_name} imports crate::{}",
                path.join("::")
            ));
        }
    }
    upward
}

#[test]
fn no_module_imports_one_above_it() {
    let src = root().join("src");
    let mut upward = Vec::new();
    let mut checked = 0;
    for f in rust_files(&src) {
        let rel = f.strip_prefix(&src).unwrap();
        // The crate root and the folder root of io/ only declare modules.
        let roots = ["lib.rs", "io/mod.rs"].map(Path::new);
        if rel.starts_with("bin") || roots.contains(&rel) {
            continue;
        }
        let module = module_of_file(rel);
        let text = std::fs::read_to_string(&f).unwrap();
        checked += crate_paths(&text, &module).len();
        upward.extend(
            upward_imports(&module, &text)
                .into_iter()
                .map(|u| format!("{}:{u}", rel.display())),
        );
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

/// The parser on the shapes the source uses, so the test above cannot pass by finding
/// nothing: inline paths, a comment's path left out, a group over several lines with a
/// nested group, and `super::` climbs from a file and from a folder's `mod.rs`.
#[test]
fn the_layer_check_finds_an_upward_import() {
    let at = |m: &[&str]| m.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let text = "use crate::daemon::state::Status;\n    let x = crate::stage::clock::now_ns(); // crate::cli\n";
    let paths = crate_paths(text, &at(&["depth", "ml"]));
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
    assert_eq!(layer_of(&["io", "npy"]).unwrap().0, 1);
    assert_eq!(layer_of(&["io", "whole"]).unwrap().0, 0);
    assert!(layer_of(&["io", "recording"]).unwrap().0 < daemon);

    // A planted grouped import in depth: found, on its line, with the nested group's
    // paths; the lower-layer ones in the group pass.
    let planted = "//! Depth.\nuse crate::{\n    device::delay::DelayPs,\n    daemon::{state::Status, server},\n    io::{npy, whole::write},\n};\n";
    let depth = at(&["depth", "planner"]);
    assert_eq!(
        upward_imports(&depth, planted),
        vec![
            "4: depth imports crate::daemon::state::Status",
            "4: depth imports crate::daemon::server",
        ]
    );
    // A `super::` climb out of depth into stage's layer: from depth/ml/kernel.rs,
    // super::super::super:: is the crate root.
    let climb = "use super::super::super::stage::Worker;\nuse super::lanes::LANES;\nuse super::super::noise;\n";
    let kernel = at(&["depth", "ml", "kernel"]);
    assert_eq!(
        crate_paths(climb, &kernel),
        vec![
            (1, vec!["stage".into(), "Worker".into()]),
            (
                2,
                vec!["depth".into(), "ml".into(), "lanes".into(), "LANES".into()]
            ),
            (3, vec!["depth".into(), "noise".into()]),
        ]
    );
    assert_eq!(
        upward_imports(&kernel, climb),
        vec!["1: depth imports crate::stage::Worker"]
    );
    // From a folder's mod.rs, one `super::` is the crate root.
    assert_eq!(
        upward_imports(&at(&["depth"]), "use super::cli::Args;\n"),
        vec!["1: depth imports crate::cli::Args"]
    );
    // `super::` beyond the root, `self`, globs and identifiers that end in "crate" or
    // "super" name nothing.
    let none =
        "use super::super::x;\nlet my_crate::y = 1; notsuper::z; use crate::depth::{self, *};\n";
    assert_eq!(
        crate_paths(none, &at(&["depth"])),
        vec![(2, vec!["depth".into()]), (2, vec!["depth".into()])]
    );
}

/// Cycles between the files of one folder known and waiting to be broken: each a set of
/// sibling modules that import one another (none today). The check below fails on any
/// other cycle, and on one of these once it is gone (so the list stays true).
const KNOWN_CYCLES: &[&[&str]] = &[];

/// The cycles among sibling modules of `files` (module path, text), each as its sorted
/// module names: an import of a sibling is any path a file names (`crate_paths`) whose
/// longest prefix that is a module of `files` is another file of the same folder.
fn sibling_cycles(files: &[(Vec<String>, String)]) -> Vec<Vec<String>> {
    let known: BTreeSet<&[String]> = files.iter().map(|(m, _)| m.as_slice()).collect();
    let index = |m: &[String]| files.iter().position(|(f, _)| f.as_slice() == m);
    let mut edges = vec![BTreeSet::new(); files.len()];
    for (i, (m, text)) in files.iter().enumerate() {
        for (_, path) in crate_paths(text, m) {
            let Some(k) = (1..=path.len()).rev().find(|&k| known.contains(&path[..k])) else {
                continue;
            };
            let target = &path[..k];
            let sibling = target.len() == m.len() && target[..k - 1] == m[..m.len() - 1];
            if sibling && target != m.as_slice() {
                edges[i].insert(index(target).unwrap());
            }
        }
    }
    // Strongly connected components by reachability (a few hundred files).
    let reach = |from: usize| {
        let mut seen = BTreeSet::from([from]);
        let mut todo = vec![from];
        while let Some(v) = todo.pop() {
            for &w in &edges[v] {
                if seen.insert(w) {
                    todo.push(w);
                }
            }
        }
        seen
    };
    let reaches: Vec<BTreeSet<usize>> = (0..files.len()).map(reach).collect();
    let mut cycles = BTreeSet::new();
    for v in 0..files.len() {
        let comp: Vec<String> = reaches[v]
            .iter()
            .filter(|&&w| reaches[w].contains(&v))
            .map(|&w| files[w].0.join("::"))
            .collect();
        if comp.len() > 1 {
            cycles.insert(comp);
        }
    }
    cycles.into_iter().collect()
}

#[test]
fn no_new_cycle_between_the_files_of_a_folder() {
    let src = root().join("src");
    let files: Vec<(Vec<String>, String)> = rust_files(&src)
        .into_iter()
        .filter(|f| !f.strip_prefix(&src).unwrap().starts_with("bin"))
        .map(|f| {
            let m = module_of_file(f.strip_prefix(&src).unwrap());
            (m, std::fs::read_to_string(&f).unwrap())
        })
        .filter(|(m, _)| m != &["lib"])
        .collect();
    let found = sibling_cycles(&files);
    let known: Vec<Vec<String>> = KNOWN_CYCLES
        .iter()
        .map(|c| c.iter().map(|s| s.to_string()).collect())
        .collect();
    let new: Vec<_> = found.iter().filter(|c| !known.contains(c)).collect();
    let gone: Vec<_> = known.iter().filter(|c| !found.contains(c)).collect();
    assert!(new.is_empty(), "new cycles between sibling files: {new:?}");
    assert!(
        gone.is_empty(),
        "cycles no longer there (take them off KNOWN_CYCLES): {gone:?}"
    );
}

/// The cycle check on a fixture tree: a two-file cycle through a grouped import and a
/// `super::` path is found; a parent and its child importing each other, and a chain
/// without a way back, are not cycles between siblings.
#[test]
fn the_cycle_check_finds_a_two_file_cycle() {
    let file = |m: &str, text: &str| {
        (
            m.split("::").map(str::to_string).collect::<Vec<_>>(),
            text.to_string(),
        )
    };
    let tree = [
        file(
            "depth",
            "pub mod a;\npub mod b;\npub mod c;\nuse self::a::X;\n",
        ),
        file(
            "depth::a",
            "use crate::{\n    depth::b::Y,\n    io::whole,\n};\nuse super::super::depth::c;\n",
        ),
        file("depth::b", "pub struct Y;\nfn f() { super::a::g(); }\n"),
        file(
            "depth::c",
            "use super::super::depth::Z; // crate::depth::a\n",
        ),
        file("io::whole", "pub fn write() {}\n"),
    ];
    assert_eq!(
        sibling_cycles(&tree),
        vec![vec!["depth::a".to_string(), "depth::b".to_string()]]
    );
    // Without the way back there is none.
    let mut acyclic = tree.clone();
    acyclic[2] = file("depth::b", "pub struct Y;\n");
    assert!(sibling_cycles(&acyclic).is_empty());
}

#[test]
fn hw_sim_never_imports_pptof() {
    let sim = root().join("hw-sim");
    for manifest in ["Cargo.toml", "royale/Cargo.toml"] {
        let text = std::fs::read_to_string(sim.join(manifest)).unwrap();
        assert!(
            !text.lines().any(|l| {
                let t = l.trim_start();
                t.starts_with("pptof ") || t.starts_with("pptof=")
            }),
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

/// The workspace's crates, lowest first, with the crates of the workspace each may depend
/// on (ARCHITECTURE.md, "Crates"): Cargo refuses a cycle, this keeps the layers themselves
/// (the protocol and the client never pull in the simulator or the estimator).
const CRATES: &[(&str, &[&str])] = &[
    ("base", &[]),
    ("protocol", &["pptof-base"]),
    ("client", &["pptof-protocol"]),
    ("hw-sim", &["pptof-base"]),
    ("hw-sim/royale", &["pptof-base", "hw-sim"]),
    (
        ".",
        &[
            "pptof-base",
            "pptof-protocol",
            "pptof-client",
            "hw-sim",
            "royale-sim",
        ],
    ),
];

/// The workspace crates a manifest's text depends on: each `name = { path = ... }` line,
/// in any dependency table.
fn path_dependencies(manifest: &str) -> Vec<String> {
    manifest
        .lines()
        .filter(|l| l.contains("path = ") && l.contains('{'))
        .filter_map(|l| l.split('=').next())
        .map(|n| n.trim().to_string())
        .filter(|n| !n.is_empty() && !n.starts_with('#') && !n.starts_with('['))
        .collect()
}

#[test]
fn each_crate_depends_only_on_the_crates_below_it() {
    let mut seen = 0;
    for (dir, allowed) in CRATES {
        let text = std::fs::read_to_string(root().join(dir).join("Cargo.toml")).unwrap();
        let deps = path_dependencies(&text);
        seen += deps.len();
        let above: Vec<_> = deps
            .iter()
            .filter(|d| !allowed.contains(&d.as_str()))
            .collect();
        assert!(
            above.is_empty(),
            "{dir}/Cargo.toml depends on {above:?}; allowed: {allowed:?}"
        );
    }
    assert!(
        seen >= 9,
        "only {seen} path dependencies found: is the reader right?"
    );
    // The reader on a manifest of the shape the workspace writes.
    let planted = "[dependencies]\npptof-base = { path = \"../base\" }\nserde.workspace = true\n\n[dev-dependencies]\nhw-sim = { path = \"../hw-sim\" }\n";
    assert_eq!(path_dependencies(planted), ["pptof-base", "hw-sim"]);
}

/// The modules of pptof that may reach the simulator (`hw_sim::`) outside their tests,
/// each with its reason; a module is named as `module_of_file` names it, and an entry
/// ending in `::*` covers the modules below it too. Everything else stands on `pptof_base` and its own code,
/// so a lab PC's path (drivers, acquisition, the estimator, the stage, the daemon's
/// service) never runs simulator code by accident.
const SIM_USERS: &[(&str, &str)] = &[
    (
        "cli::*",
        "the offline tools simulate scenes and read scene files",
    ),
    ("study::*", "the paper's studies run on the simulated world"),
    (
        "daemon::bench",
        "the `[sim]` bench: hw-sim's instruments behind the drivers",
    ),
    (
        "daemon::prepare",
        "the `[sim]` world built from the config's scene",
    ),
    (
        "daemon",
        "a test's `Handle` holds the `[sim]` bench it started",
    ),
    (
        "daemon::wiring",
        "the daemon runs on the `[sim]` bench and world it opened",
    ),
    (
        "daemon::setup",
        "the `[sim]` world's own reference; the scene file's geometry",
    ),
    (
        "device::pmd::sim",
        "the PMD board's link over hw-sim's simulated board",
    ),
    (
        "depth::model_curves",
        "the lamps' reference curves from the forward model",
    ),
    (
        "depth::placement",
        "the bench's geometry is written as a scene file",
    ),
    (
        "depth::intrinsics",
        "the camera's intrinsics from a scene file",
    ),
    (
        "stage::setup",
        "a setup's bench geometry is a scene file's text",
    ),
];

/// The lines of `text` outside comments and unit-test modules that name `hw_sim::`.
fn sim_lines(text: &str) -> Vec<usize> {
    let lines: Vec<&str> = text.lines().collect();
    let end = (0..lines.len())
        .find(|&i| {
            lines[i].trim() == "#[cfg(test)]"
                && lines
                    .get(i + 1)
                    .is_some_and(|l| l.trim_start().starts_with("mod "))
        })
        .unwrap_or(lines.len());
    (0..end)
        .filter(|&i| {
            let code = lines[i].split("//").next().unwrap_or("");
            code.contains("hw_sim::")
        })
        .map(|i| i + 1)
        .collect()
}

#[test]
fn only_the_named_modules_reach_the_simulator() {
    let src = root().join("src");
    let mut strays = Vec::new();
    let mut used = BTreeSet::new();
    for f in rust_files(&src) {
        let rel = f.strip_prefix(&src).unwrap();
        if rel.starts_with("bin") || rel.file_name().is_some_and(|n| n == "tests.rs") {
            continue;
        }
        let module = module_of_file(rel).join("::");
        let text = std::fs::read_to_string(&f).unwrap();
        let lines = sim_lines(&text);
        if lines.is_empty() {
            continue;
        }
        let allowed = SIM_USERS.iter().find(|(m, _)| match m.strip_suffix("::*") {
            Some(folder) => module == folder || module.starts_with(&format!("{folder}::")),
            None => module == *m,
        });
        match allowed {
            Some((m, _)) => {
                used.insert(*m);
            }
            None => strays.push(format!("{}:{lines:?}", rel.display())),
        }
    }
    assert!(
        strays.is_empty(),
        "modules that name hw_sim:: outside their tests (use pptof_base, or add the module \
         to SIM_USERS with its reason):\n{}",
        strays.join("\n")
    );
    let stale: Vec<_> = SIM_USERS
        .iter()
        .map(|(m, _)| *m)
        .filter(|m| !used.contains(m))
        .collect();
    assert!(
        stale.is_empty(),
        "SIM_USERS entries that no longer reach the simulator: {stale:?}"
    );
}

/// The simulator check's reader: a comment's and a test module's `hw_sim::` do not count.
#[test]
fn the_simulator_check_reads_code_only() {
    let text = "use pptof_base::rng::Rng;\n\
                // hw_sim::world is not named here\n\
                fn f() { hw_sim::world::World::new(); }\n\
                #[cfg(test)]\n\
                mod tests {\n    use hw_sim::rng::Rng;\n}\n";
    assert_eq!(sim_lines(text), vec![3]);
}

/// Every folder of `src/` says in its module comment what it may import, as
/// ARCHITECTURE.md promises.
#[test]
fn every_folder_says_what_it_may_import() {
    let src = root().join("src");
    let mut silent = Vec::new();
    let mut folders = 0;
    for e in std::fs::read_dir(&src).unwrap() {
        let dir = e.unwrap().path();
        let m = dir.join("mod.rs");
        if !m.exists() {
            continue;
        }
        folders += 1;
        let text = std::fs::read_to_string(&m).unwrap();
        let says = text
            .lines()
            .take_while(|l| l.starts_with("//!"))
            .any(|l| l.contains("**Imports:**"));
        if !says {
            silent.push(m.strip_prefix(&src).unwrap().display().to_string());
        }
    }
    assert!(folders >= 8, "only {folders} folders under src/");
    assert!(
        silent.is_empty(),
        "module comments without **Imports:**: {silent:?}"
    );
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

/// Lines past which a function outside the tests must say why in its doc comment.
const MAX_FN_LINES: usize = 150;

/// The functions of `text` longer than `max` lines (signature to closing brace, as
/// rustfmt lays them out: the closing brace alone at the `fn` line's indentation) whose
/// doc comment has no `Length:` line: (name, first line, lines). Unit-test modules
/// (`#[cfg(test)]` then `mod`, to the file's end as this codebase writes them) are not
/// read.
fn long_functions(text: &str, max: usize) -> Vec<(String, usize, usize)> {
    let lines: Vec<&str> = text.lines().collect();
    let end = (0..lines.len())
        .find(|&i| {
            lines[i].trim() == "#[cfg(test)]"
                && lines
                    .get(i + 1)
                    .is_some_and(|l| l.trim_start().starts_with("mod "))
        })
        .unwrap_or(lines.len());
    let mut out = Vec::new();
    for i in 0..end {
        let l = lines[i];
        let t = l.trim_start();
        let Some(at) = t.find("fn ") else { continue };
        let head = &t[..at];
        let qualifiers = head.split_whitespace().all(|w| {
            w.starts_with("pub") || ["const", "async", "unsafe", "extern", "\"C\""].contains(&w)
        });
        if !qualifiers || t.starts_with("//") {
            continue;
        }
        let name: String = t[at + 3..]
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect();
        if name.is_empty() {
            continue;
        }
        let indent = &l[..l.len() - t.len()];
        // A declaration without a body, or a body on the signature's line.
        let sig_end =
            (i..end).find(|&j| lines[j].contains('{') || lines[j].trim_end().ends_with(';'));
        let Some(sig_end) = sig_end else { continue };
        if !lines[sig_end].contains('{') || lines[sig_end].trim_end().ends_with('}') {
            continue;
        }
        let close = format!("{indent}}}");
        let Some(last) = (sig_end + 1..end).find(|&j| lines[j] == close) else {
            continue;
        };
        let n = last - i + 1;
        if n <= max {
            continue;
        }
        let doc = lines[..i]
            .iter()
            .rev()
            .take_while(|d| {
                let d = d.trim_start();
                d.starts_with("///") || d.starts_with("#[")
            })
            .any(|d| d.trim_start().starts_with("/// Length:"));
        if !doc {
            out.push((name, i + 1, n));
        }
    }
    out
}

#[test]
fn long_functions_say_why_at_their_top() {
    let mut long = Vec::new();
    for dir in ["src", "hw-sim/src", "hw-sim/royale/src"] {
        for f in rust_files(&root().join(dir)) {
            if f.file_name().is_some_and(|n| n == "tests.rs") {
                continue;
            }
            let text = std::fs::read_to_string(&f).unwrap();
            for (name, line, n) in long_functions(&text, MAX_FN_LINES) {
                long.push(format!("{}:{line} {name} ({n} lines)", f.display()));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over {MAX_FN_LINES} lines without a `/// Length:` line in their doc:\n{}",
        long.join("\n")
    );
}

#[test]
fn the_function_length_check_finds_a_long_function() {
    let body = |n: usize| "        let x = 1;\n".repeat(n);
    let text = format!(
        "impl A {{\n    /// Short.\n    pub fn short(&self) {{\n{}    }}\n\n    /// Long.\n    pub(crate) unsafe fn long(\n        &self,\n    ) -> u8 {{\n{}    }}\n\n    /// Long, and says why.\n    /// Length: one flat list of checks.\n    fn explained() {{\n{}    }}\n    fn declared(&self);\n}}\n\n#[cfg(test)]\nmod tests {{\n    fn in_tests() {{\n{}    }}\n}}\n",
        body(10),
        body(160),
        body(160),
        body(160)
    );
    let found = long_functions(&text, MAX_FN_LINES);
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(found[0].0, "long");
    assert_eq!(found[0].2, 164);
}
