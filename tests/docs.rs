//! The documentation against the code: every preset TOML of `configs/presets/` is offered by
//! `pickplace train --help` and has exactly one row in the one presets table of
//! `docs/presets.md`, and every relative link and image of the README, ARCHITECTURE.md and the
//! guide (`docs/*.md`) points at a file that exists.

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository root (the crate's manifest directory).
fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The preset names: the stems of `configs/presets/*.toml`, sorted.
fn preset_names() -> BTreeSet<String> {
    let dir = root().join("configs/presets");
    let names: BTreeSet<String> = fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .map(|entry| entry.expect("a directory entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "toml"))
        .map(|path| {
            path.file_stem()
                .and_then(|stem| stem.to_str())
                .expect("a UTF-8 file name")
                .to_string()
        })
        .collect();
    assert!(!names.is_empty(), "no presets in {}", dir.display());
    names
}

/// The markdown text with fenced code blocks (``` … ```) blanked out, line for line.
fn without_fences(text: &str) -> Vec<&str> {
    let mut in_fence = false;
    text.lines()
        .map(|line| {
            if line.trim_start().starts_with("```") {
                in_fence = !in_fence;
                ""
            } else if in_fence {
                ""
            } else {
                line
            }
        })
        .collect()
}

/// The cells of a markdown table row (`| a | b |`), trimmed; `\|` does not split a cell.
fn cells(row: &str) -> Vec<String> {
    let inner = row.trim().trim_start_matches('|');
    let inner = inner.strip_suffix('|').unwrap_or(inner);
    let mut out = vec![String::new()];
    let mut chars = inner.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '\\' if chars.peek() == Some(&'|') => {
                out.last_mut().unwrap().push('|');
                chars.next();
            }
            '|' => out.push(String::new()),
            _ => out.last_mut().unwrap().push(c),
        }
    }
    out.into_iter()
        .map(|cell| cell.trim().to_string())
        .collect()
}

/// One markdown table: its header cells and its body rows' cells (the separator row dropped).
struct Table {
    header: Vec<String>,
    rows: Vec<Vec<String>>,
}

/// Every table of a markdown text outside code fences: runs of consecutive lines starting with
/// `|` whose second line is a separator row.
fn tables(text: &str) -> Vec<Table> {
    let mut tables = Vec::new();
    let mut block: Vec<&str> = Vec::new();
    let lines = without_fences(text);
    for line in lines.iter().copied().chain(std::iter::once("")) {
        if line.trim_start().starts_with('|') {
            block.push(line);
            continue;
        }
        if block.len() >= 2 {
            let separator = cells(block[1]);
            let is_separator = separator.iter().all(|cell| {
                !cell.is_empty() && cell.chars().all(|c| c == '-' || c == ':' || c == ' ')
            });
            if is_separator {
                tables.push(Table {
                    header: cells(block[0]),
                    rows: block[2..].iter().map(|row| cells(row)).collect(),
                });
            }
        }
        block.clear();
    }
    tables
}

/// `train --help` offers every preset of `configs/presets/` under `--preset`, and nothing
/// else: its "[possible values: …]" list equals the set of preset files.
#[test]
fn every_preset_toml_is_listed_by_train_help() {
    let output = Command::new(env!("CARGO_BIN_EXE_pickplace"))
        .args(["train", "--help"])
        .output()
        .expect("running pickplace train --help");
    assert!(output.status.success(), "train --help failed: {output:?}");
    let help = String::from_utf8(output.stdout).expect("UTF-8 help");
    // clap wraps the help text, inside "[possible values: …]" too: compare with the whitespace
    // runs collapsed, then with the list's whitespace removed (wrapping only inserts whitespace).
    let help = help.split_whitespace().collect::<Vec<_>>().join(" ");
    let start = help
        .find("[possible values:")
        .expect("train --help lists the presets' possible values");
    let list = &help[start + "[possible values:".len()..];
    let list = &list[..list.find(']').expect("the possible values end with ]")];
    let joined: String = list.chars().filter(|c| !c.is_whitespace()).collect();
    let listed: BTreeSet<String> = joined.split(',').map(str::to_string).collect();
    let presets = preset_names();
    for name in &presets {
        assert!(
            listed.contains(name),
            "preset {name} (configs/presets/{name}.toml) is not listed by train --help: {listed:?}"
        );
    }
    for name in &listed {
        assert!(
            presets.contains(name),
            "train --help lists {name}, which has no configs/presets/{name}.toml"
        );
    }
}

/// `docs/presets.md` has one presets table (header cell "preset"); every preset of
/// `configs/presets/` has exactly one row on the page whose first cell is its name in
/// backticks, that row is in the presets table, and every row of the presets table names an
/// existing preset.
#[test]
fn every_preset_toml_has_exactly_one_row_in_the_presets_table() {
    let path = root().join("docs/presets.md");
    let text = fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let tables = tables(&text);
    let preset_tables: Vec<&Table> = tables
        .iter()
        .filter(|t| t.header.first().is_some_and(|cell| cell == "preset"))
        .collect();
    assert_eq!(
        preset_tables.len(),
        1,
        "docs/presets.md must have exactly one table whose first column is \"preset\""
    );
    let presets_table = preset_tables[0];
    let presets = preset_names();

    for row in &presets_table.rows {
        let first = row.first().map(String::as_str).unwrap_or("");
        let name = first
            .strip_prefix('`')
            .and_then(|rest| rest.strip_suffix('`'))
            .unwrap_or_else(|| {
                panic!("presets table row does not start with a preset in backticks: {row:?}")
            });
        assert!(
            presets.contains(name),
            "the presets table has a row for {name}, which has no configs/presets/{name}.toml"
        );
    }

    for name in &presets {
        let cell = format!("`{name}`");
        let on_page = tables
            .iter()
            .flat_map(|t| &t.rows)
            .filter(|row| row.first() == Some(&cell))
            .count();
        let in_table = presets_table
            .rows
            .iter()
            .filter(|row| row.first() == Some(&cell))
            .count();
        assert_eq!(
            on_page, 1,
            "preset {name} must have exactly one row in docs/presets.md (found {on_page})"
        );
        assert_eq!(
            in_table, 1,
            "preset {name}'s row must be in the presets table"
        );
    }
}

/// The markdown files whose links are checked: README.md, ARCHITECTURE.md and docs/*.md.
fn documentation_files() -> Vec<PathBuf> {
    let mut files = vec![root().join("README.md"), root().join("ARCHITECTURE.md")];
    let mut guide: Vec<PathBuf> = fs::read_dir(root().join("docs"))
        .expect("reading docs/")
        .map(|entry| entry.expect("a directory entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "md"))
        .collect();
    guide.sort();
    files.extend(guide);
    files
}

/// The targets of the inline links and images (`[text](target)`, `![alt](target)`) of a
/// markdown text, outside fenced code blocks and inline code spans.
fn link_targets(text: &str) -> Vec<String> {
    let prose = without_fences(text).join("\n");
    // Inline code spans may cross line breaks; blank them out, keeping everything else.
    let mut plain = String::with_capacity(prose.len());
    let mut in_code = false;
    for c in prose.chars() {
        if c == '`' {
            in_code = !in_code;
        } else if !in_code {
            plain.push(c);
        }
    }
    let mut targets = Vec::new();
    let mut rest = plain.as_str();
    while let Some(at) = rest.find("](") {
        let after = &rest[at + 2..];
        let end = after.find(')').unwrap_or(after.len());
        let target = after[..end].split_whitespace().next().unwrap_or("");
        targets.push(target.trim_matches(|c| c == '<' || c == '>').to_string());
        rest = &after[end..];
    }
    targets
}

/// Every relative link and image in README.md, ARCHITECTURE.md and docs/*.md resolves to an
/// existing file or folder, relative to the page's own folder (web links and pure #anchors are
/// skipped; a #fragment is stripped before the check).
#[test]
fn relative_links_and_images_in_the_docs_point_at_existing_files() {
    let mut checked = 0;
    let mut broken = Vec::new();
    for file in documentation_files() {
        let text = fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        let dir = file.parent().expect("a file has a folder");
        for target in link_targets(&text) {
            if target.is_empty()
                || target.starts_with('#')
                || target.starts_with("http://")
                || target.starts_with("https://")
                || target.starts_with("mailto:")
            {
                continue;
            }
            let path = target.split('#').next().unwrap_or("");
            checked += 1;
            if !dir.join(path).exists() {
                broken.push(format!("{}: {target}", file.display()));
            }
        }
    }
    assert!(
        checked >= 20,
        "only {checked} relative links found: is the link scanner broken?"
    );
    assert!(broken.is_empty(), "broken links:\n{}", broken.join("\n"));
}
