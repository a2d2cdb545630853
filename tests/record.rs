//! Recording and evaluation run their episodes in parallel and give the same files and
//! figures for any thread count: every random draw is made in episode order before the
//! episodes run, and results are written in episode order. The same with progress shown
//! or not: the two-thread runs report progress, and count every episode once. Writing the
//! floor masks beside a recording (`--masks`) leaves the recording as it is.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use omnipilot::config::Config;
use omnipilot::demo::record::{record, RecordOptions};
use omnipilot::eval::{eval, EvalOptions};
use omnipilot::progress::{LineRate, Progress};
use omnipilot::task::Task;

/// Progress lines into a buffer the test reads back: a line at every 10 % step.
#[derive(Clone, Default)]
struct Lines(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Lines {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Lines {
    fn progress(&self, label: &str) -> Progress {
        let rate = LineRate {
            step_percent: 10,
            min_gap_s: 0.0,
            every_s: 1e9,
        };
        let clock = Arc::new(omnipilot::clock::MonotonicClock::new());
        Progress::lines(label, Box::new(self.clone()), clock, rate)
    }

    /// The `N/T (P %)` of every line.
    fn positions(&self) -> Vec<String> {
        let text = String::from_utf8(self.0.lock().unwrap().clone()).unwrap();
        text.lines()
            .map(|l| {
                let (_, rest) = l.split_once(": episodes ").expect("an episodes line");
                rest.split(',').next().unwrap().to_string()
            })
            .collect()
    }
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn rig() -> PathBuf {
    root().join("calib/sim_omni_640x480/rig.toml")
}

fn record_with(
    threads: usize,
    out: &Path,
    progress: &Progress,
    masks: bool,
) -> (Vec<u8>, Vec<u8>, usize) {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let summary = pool
        .install(|| {
            record(
                &RecordOptions {
                    task: Task::Avoid,
                    world: root().join("worlds/cluttered_room.toml"),
                    rig: rig(),
                    episodes: 3,
                    seed: 4,
                    duration_s: Some(3.0),
                    out_csv: out.to_path_buf(),
                    config: Config::load(&root().join("models/wander.toml")).unwrap(),
                    label: None,
                    masks,
                },
                progress,
            )
        })
        .unwrap();
    let csv = std::fs::read(out).unwrap();
    let mcap = std::fs::read(out.with_extension("mcap")).unwrap();
    // The MCAP's messages, their times relative to the recording's start (which is the
    // wall clock's) and their payloads without the absolute stamps.
    let mut data = Vec::new();
    let mut t0 = None;
    for m in mcap::MessageStream::new(&mcap).unwrap() {
        let m = m.unwrap();
        let t0 = *t0.get_or_insert(m.log_time);
        data.extend_from_slice(m.channel.topic.as_bytes());
        data.extend_from_slice(&(m.log_time - t0).to_le_bytes());
        let mut v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if let Some(o) = v.as_object_mut() {
            o.remove("timestamp");
        }
        data.extend_from_slice(v.to_string().as_bytes());
    }
    (csv, data, summary.rows)
}

#[test]
fn a_recording_is_the_same_on_one_thread_and_on_two() {
    let dir = tempfile::tempdir().unwrap();
    let (csv1, mcap1, rows) =
        record_with(1, &dir.path().join("one.csv"), &Progress::quiet(), false);
    let lines = Lines::default();
    let progress = lines.progress("record avoid");
    // The two-thread run also writes the floor masks (`--masks`): beside the same CSV.
    let (csv2, mcap2, _) = record_with(2, &dir.path().join("two.csv"), &progress, true);
    let masks = std::fs::read_to_string(dir.path().join("two.masks.csv")).unwrap();
    assert_eq!(masks.lines().count(), rows + 1, "a mask row per CSV row");
    assert!(masks.lines().all(|l| l.split(',').count() == 2 + 400));
    assert!(!dir.path().join("one.masks.csv").exists());
    // 3 episodes: each one a third, so a line per episode, the last at 3/3.
    assert_eq!(
        lines.positions(),
        ["1/3 (33 %)", "2/3 (66 %)", "3/3 (100 %)"]
    );
    // 3 episodes × 30 ticks, less the ticks before the first frame was perceived.
    assert!(rows >= 80, "{rows} rows");
    assert_eq!(
        String::from_utf8_lossy(&csv1).lines().count(),
        rows + 1,
        "header and one line per row"
    );
    assert!(csv1 == csv2, "the CSVs differ");
    assert!(mcap1 == mcap2, "the recorded messages differ");
}

#[test]
fn an_evaluation_is_the_same_on_one_thread_and_on_two() {
    let dir = tempfile::tempdir().unwrap();
    let lines = Lines::default();
    let summary = |threads: usize, progress: &Progress| {
        let s = eval(
            &EvalOptions {
                config: Config::load(&root().join("models/avoid.toml")).unwrap(),
                world: root().join("worlds/cluttered_eval.toml"),
                rig: rig(),
                task: Task::Avoid,
                episodes: 3,
                seed: 2,
                duration_s: Some(4.0),
                safety: true,
                out: dir.path().join(format!("t{threads}")),
                threads,
                trace: false,
                label: None,
            },
            progress,
        )
        .unwrap();
        serde_json::to_string(&s.results).unwrap()
    };
    let one = summary(1, &Progress::quiet());
    assert!(one.contains("\"distance_m\""), "{one}");
    assert_eq!(one, summary(2, &lines.progress("eval avoid")));
    assert_eq!(
        lines.positions(),
        ["1/3 (33 %)", "2/3 (66 %)", "3/3 (100 %)"]
    );
}
