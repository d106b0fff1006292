//! Storage faults lose nothing and fool nobody (docs/faults.md, "Storage faults"): a damaged
//! checkpoint is refused, never resumed into another result; a disk that fills under a run, or
//! an output folder that becomes unwritable, fails it loudly with whole rows on disk, and
//! `skidsim resume` completes it once the fault is gone.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use skidsim_protocol::saved::SavedRun;
use tempfile::TempDir;

use common::*;

/// The paper's run shortened to 30 s: checkpoints at 10 and 20 s.
const SECONDS: f64 = 30.0;

/// `skidsim resume OUT`, waited for with a timeout.
fn resume(out: &Path) -> Output {
    let child = Command::new(env!("CARGO_BIN_EXE_skidsim"))
        .arg("resume")
        .arg(out)
        .arg("--quiet")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut run = Guard(child);
    let status = run.wait_timeout(RUN_TIMEOUT);
    let (stdout, stderr) = run.take_output();
    Output {
        status,
        stdout: stdout.into_bytes(),
        stderr: stderr.into_bytes(),
    }
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// Every row of samples.csv is whole: the header's number of fields, and a line end.
fn whole_rows(csv: &Path) -> u64 {
    let text = std::fs::read_to_string(csv).unwrap();
    assert!(text.ends_with('\n'), "{} ends in a torn row", csv.display());
    let fields = text.lines().next().unwrap().split(',').count();
    for (i, line) in text.lines().enumerate() {
        assert_eq!(line.split(',').count(), fields, "line {} is torn", i + 1);
    }
    text.lines().count() as u64 - 1
}

/// A run whose time-master is killed after its first checkpoint: its folder (checkpoint.bin
/// of step 10 000 in it) and the unfaulted digest.
fn interrupted_run() -> (TempDir, PathBuf, String) {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let reference = in_process_digest(&scenario);
    let out = dir.path().join("out");
    let done = finish(
        start_run(&scenario, &out, &["--kill", "time-master@12"]),
        &out,
    );
    assert_eq!(done.status.code(), Some(1), "{}", done.stderr);
    (dir, out, reference)
}

/// Every bit of a real checkpoint flipped, one at a time, is refused by the reader `skidsim
/// resume` and the time-master use (the checksum covers every byte, so no bit goes unread);
/// `skidsim resume` itself refuses a flipped bit (among them the two offsets that once resumed
/// into another digest with exit 0), a truncated file and an empty one with exit 2 naming the
/// file, moving nothing; the intact file then resumes to the unfaulted digest.
#[test]
fn every_flipped_bit_of_a_checkpoint_is_refused_and_the_intact_one_resumes() {
    let (_dir, out, reference) = interrupted_run();
    let run_id = summary(&out)["network"]["run_id"]
        .as_str()
        .unwrap()
        .to_string();
    let file = out.join("checkpoint.bin");
    let intact = std::fs::read(&file).unwrap();
    assert_eq!(
        SavedRun::read(&file, &run_id).unwrap().checkpoint.step,
        10_000
    );
    let flipped = out.join("flipped.bin");
    for bit in 0..intact.len() * 8 {
        let mut bytes = intact.clone();
        bytes[bit / 8] ^= 1 << (bit % 8);
        std::fs::write(&flipped, &bytes).unwrap();
        let refused = SavedRun::read(&flipped, &run_id).expect_err("a flipped bit was accepted");
        assert!(refused.contains("checksum"), "bit {bit}: {refused}");
    }
    eprintln!("{} bits flipped, each refused", intact.len() * 8);
    std::fs::remove_file(&flipped).unwrap();

    let rows = whole_rows(&out.join("samples.csv"));
    let mut damaged = vec![];
    for byte in [400, 1500, intact.len() - 1] {
        let mut bytes = intact.clone();
        bytes[byte] ^= 0x10;
        damaged.push((format!("byte {byte} flipped"), bytes));
    }
    damaged.push(("truncated".into(), intact[..intact.len() / 2].to_vec()));
    damaged.push(("empty".into(), vec![]));
    for (what, bytes) in damaged {
        std::fs::write(&file, bytes).unwrap();
        let o = resume(&out);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{what}: {stderr}");
        assert!(
            stderr.contains(&file.display().to_string()) && stderr.contains("checksum"),
            "{what}: {stderr}"
        );
        assert_eq!(whole_rows(&out.join("samples.csv")), rows, "{what}");
    }
    std::fs::write(&file, &intact).unwrap();
    let o = resume(&out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(summary(&out)["digest"], reference);
}

/// The output folder on a 14 MB tmpfs: samples.csv (about 820 bytes a row) fills it after
/// the checkpoint of 10 s, before the one of 20 s. The run fails (exit 1) naming samples.csv
/// and the reason, every row on disk is whole, checkpoint.bin is whole, and once the tmpfs
/// has room again `skidsim resume` completes the run to the unfaulted digest.
#[test]
fn a_full_disk_fails_the_run_loudly_and_resume_completes_it_once_there_is_room() {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let reference = in_process_digest(&scenario);
    let disk = match Tmpfs::mount(&dir.path().join("disk"), 14) {
        Ok(disk) => disk,
        Err(why) => {
            eprintln!("SKIPPED, NOT PASSED: no tmpfs: {why}");
            return;
        }
    };
    let out = disk.0.join("out");
    let done = finish(start_run(&scenario, &out, &[]), &out);
    assert_eq!(done.status.code(), Some(1), "{}", done.stderr);
    let csv = out.join("samples.csv");
    assert!(
        done.stderr
            .contains(&format!("cannot write {}", csv.display()))
            && done.stderr.contains("No space left on device"),
        "{}",
        done.stderr
    );
    let rows = whole_rows(&csv);
    eprintln!("{rows} whole rows before the disk was full");
    assert!((10_000..20_000).contains(&rows), "{rows} rows");
    let run_id = done.summary["network"]["run_id"].as_str().unwrap();
    assert_eq!(done.summary["completed"], false);
    let saved = SavedRun::read(&out.join("checkpoint.bin"), run_id).unwrap();
    assert_eq!(saved.checkpoint.step, 10_000);

    disk.resize(64);
    resume_completes(&out, &reference);
}

/// The output folder made unwritable (immutable) once the run has recorded past its first
/// checkpoint: the checkpoint of 20 s cannot be saved. The run fails (exit 1) naming
/// checkpoint.bin and the reason, every row on disk is whole, checkpoint.bin is the one of
/// 10 s, and once the folder is writable again `skidsim resume` completes the run to the
/// unfaulted digest.
#[test]
fn an_output_folder_made_unwritable_fails_the_run_loudly_and_resume_completes_it() {
    let dir = TempDir::new().unwrap();
    let scenario = shortened("paper.toml", SECONDS, dir.path());
    let reference = in_process_digest(&scenario);
    let out = dir.path().join("out");
    let folder = match Unwritable::at(&out) {
        Ok(folder) => folder,
        Err(why) => {
            eprintln!("SKIPPED, NOT PASSED: the folder cannot be made immutable: {why}");
            return;
        }
    };
    let mut run = start_run(&scenario, &out, &[]);
    // 10 500 rows of about 820 bytes: past the checkpoint of 10 s.
    let csv = wait_for_csv_bytes(&mut run, &out, 10_500 * 820, RUN_TIMEOUT);
    folder.freeze();
    let done = finish(run, &out);
    folder.thaw();
    assert_eq!(done.status.code(), Some(1), "{}", done.stderr);
    let checkpoint = out.join("checkpoint.bin");
    assert!(
        done.stderr.contains(&checkpoint.display().to_string())
            && done.stderr.contains("Operation not permitted")
            && done.stderr.contains("skidsim resume"),
        "{}",
        done.stderr
    );
    let rows = whole_rows(&csv);
    assert!((10_000..30_000).contains(&rows), "{rows} rows");
    let run_id = done.summary["network"]["run_id"].as_str().unwrap();
    let saved = SavedRun::read(&checkpoint, run_id).unwrap();
    assert_eq!(saved.checkpoint.step, 10_000);

    resume_completes(&out, &reference);
}

/// `skidsim resume OUT` completes the run to `reference`, every one of its rows whole.
fn resume_completes(out: &Path, reference: &str) {
    let o = resume(out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(summary(out)["digest"], reference);
    assert_eq!(whole_rows(&out.join("samples.csv")), 30_000);
}
