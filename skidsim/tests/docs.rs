//! The repository explains itself: every `docs/<file>.md` that the code, scripts and docs name
//! exists, every `§N` or `§N.M` they cite is a heading of docs/model.md (the only document with
//! numbered sections), and no text names a file outside the checkout.

use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The project's own text files: sources, scripts, configuration and docs.
fn project_files() -> Vec<PathBuf> {
    let mut files = Vec::new();
    let mut dirs = vec![repo()];
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let name = path.file_name().unwrap().to_string_lossy().to_string();
            if path.is_dir() {
                if !name.starts_with('.')
                    && !["target", "out", "vectors"].contains(&name.as_str())
                    && !name.ends_with(".egg-info")
                {
                    dirs.push(path);
                }
            } else if ["rs", "py", "sh", "toml", "yaml", "md", "Dockerfile"]
                .iter()
                .any(|ext| name.ends_with(ext))
                || ["paper", "test", "run"].contains(&name.as_str())
            {
                files.push(path);
            }
        }
    }
    assert!(files.len() > 50, "found only {} files", files.len());
    files
}

/// The numbers of docs/model.md's headings: "1", "8", "8.1", "11.1", ...
fn model_sections() -> Vec<String> {
    let text = std::fs::read_to_string(repo().join("docs/model.md")).unwrap();
    text.lines()
        .filter_map(|l| l.strip_prefix("## ").or_else(|| l.strip_prefix("### ")))
        .filter_map(|h| {
            let number = h.split_whitespace().next()?.trim_end_matches('.');
            number
                .chars()
                .all(|c| c.is_ascii_digit() || c == '.')
                .then(|| number.to_string())
        })
        .collect()
}

/// The section numbers cited after `§` (ranges such as `§8.1–8.3` give both ends).
fn cited_sections(text: &str) -> Vec<String> {
    let mut cited = Vec::new();
    for part in text.split('§').skip(1) {
        for end in part.splitn(2, [' ', ',', ')', ';', ':', '\n']).take(1) {
            for number in end.split(['–', '-']) {
                let number = number.trim_end_matches(['.', '`', '\'', '"']);
                if !number.is_empty() && number.chars().all(|c| c.is_ascii_digit() || c == '.') {
                    cited.push(number.to_string());
                }
            }
        }
    }
    cited
}

#[test]
fn every_section_cited_is_a_heading_of_the_model_doc() {
    let sections = model_sections();
    assert!(sections.contains(&"8.3".to_string()), "{sections:?}");
    let mut missing = Vec::new();
    for file in project_files() {
        let text = std::fs::read_to_string(&file).unwrap_or_default();
        for number in cited_sections(&text) {
            if !sections.contains(&number) {
                missing.push(format!("{}: §{number}", file.display()));
            }
        }
    }
    assert!(
        missing.is_empty(),
        "not a heading of docs/model.md: {missing:#?}"
    );
}

#[test]
fn every_doc_named_exists_and_nothing_outside_the_checkout_is() {
    let mut wrong = Vec::new();
    for file in project_files() {
        let text = std::fs::read_to_string(&file).unwrap_or_default();
        for part in text.split("docs/").skip(1) {
            let name: String = part
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || ['_', '-', '.', '/'].contains(c))
                .collect();
            let name = name.trim_end_matches('.');
            if name.ends_with(".md") && !repo().join("docs").join(name).exists() {
                wrong.push(format!("{}: docs/{name} does not exist", file.display()));
            }
        }
        for outside in ["../shared", "MODEL.md", "ARCHITECTURE.md", "ZENOH.md"] {
            if text.contains(outside) && !file.ends_with("tests/docs.rs") {
                wrong.push(format!("{}: names {outside}", file.display()));
            }
        }
    }
    assert!(wrong.is_empty(), "{wrong:#?}");
}

#[test]
fn the_citations_are_read_as_written() {
    assert_eq!(
        cited_sections("(docs/model.md §8.1–8.3) and §11, §6."),
        ["8.1", "8.3", "11", "6"]
    );
}
