//! `omnipilot train context`: context segments (OL, OR, L, R, S, DE) cut from recordings
//! of `omnipilot record` (any task), their perceptual traces, the "add one more"
//! cross-validation of DTW and LCSS matching (thesis §5.2; the rule, the trace and the
//! matching are `learn::context`), and the labelled reference set as a model file.
//!
//! Columns read by name: `demo`, `t_s`, `v_m_s`, `w_rad_s`, `dc_m`, `inv_dc_per_m`,
//! `theta_c_rad`, `beta_rad`, `sector_15_dmin_m`, `sector_00_dmin_m`, `sector_01_dmin_m`,
//! and `scenario` (needed with `--scenario`, else read when present). A demonstration is a
//! run of consecutive rows with the same `demo` in one file. `--scenario S` keeps the
//! segments whose rows carry label S, and puts β into the trace only for `corridor`.
//!
//! Also trains the context RNNs (`learn::context::one_step_rnns`: the next κ per context,
//! seed 1; `--rnn-inputs` says whether they read κ too), reports their test MSE and keeps
//! them in the set, which makes it a behavior model (`decide::learned`). Writes `DIR/context_cv.json` (segments per context,
//! accuracy per prefix length 1…20 for
//! DTW and LCSS, overall and per context, the confusion at length 20, the parameters),
//! `DIR/context_cv.svg` (accuracy against prefix length, both methods) and
//! `DIR/context_set.json` (the reference set with its networks, kind `context_set`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context as _;

use crate::learn::context::{
    add_one_more_cv, Context, ContextSetFile, CvResult, DemoTicks, LabelRule, MatchParams, Method,
    RnnInputs, Segment, Tick, TraceSpec, MAX_TRACE,
};
use crate::learn::csv::{read_csv_text, CsvError, CsvReader};
use crate::model_file::VersionedModel;
use crate::plot::CurvePlot;
use crate::scenario::Scenario;

/// Prefix lengths in the printed table.
pub const TABLE_LENGTHS: [usize; 5] = [1, 5, 10, 15, 20];

#[derive(Debug, Clone)]
pub struct ContextTrainJob {
    pub csv: Vec<PathBuf>,
    pub scenario: Option<Scenario>,
    pub rule: LabelRule,
    pub matching: MatchParams,
    /// What the context networks read.
    pub rnn_inputs: RnnInputs,
    /// α in the trace (an extension of the thesis's trace).
    pub trace_alpha: bool,
    /// The run-time query length written into the set.
    pub run_trace_ticks: usize,
    pub out_dir: PathBuf,
}

/// One method's cross-validation results.
#[derive(Debug, Clone, serde::Serialize)]
pub struct MethodReport {
    /// Accuracy at prefix length 1, 2, … 20.
    pub accuracy: Vec<f64>,
    /// Per context (with queries): accuracy at length 1 … 20.
    pub accuracy_per_context: BTreeMap<String, Vec<f64>>,
    /// At length 20, rows true, columns predicted, in `contexts` order.
    pub confusion_at_20: Vec<Vec<usize>>,
}

/// `context_cv.json`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ContextTrainSummary {
    pub recordings: Vec<String>,
    pub scenario: Option<Scenario>,
    pub features: Vec<String>,
    pub rule: LabelRule,
    pub matching: MatchParams,
    pub max_trace: usize,
    pub rows: usize,
    pub demos: usize,
    pub contexts: Vec<String>,
    pub segments: usize,
    pub segments_per_context: BTreeMap<String, usize>,
    /// Mean segment length (ticks) per context.
    pub mean_ticks_per_context: BTreeMap<String, f64>,
    pub dtw: MethodReport,
    pub lcss: MethodReport,
    /// The context RNNs predicting the next κ (seed 1), one per context.
    pub rnn: Vec<crate::learn::context::ContextRnn>,
    pub model: String,
    pub plot: String,
    pub report: String,
}

fn method_report(cv: &CvResult, method: Method) -> MethodReport {
    let confusion = match method {
        Method::Dtw => &cv.dtw_confusion,
        Method::Lcss => &cv.lcss_confusion,
    };
    MethodReport {
        accuracy: (1..=MAX_TRACE).map(|k| cv.accuracy(method, k)).collect(),
        accuracy_per_context: Context::ALL
            .iter()
            .filter(|&&c| cv.queries_per_context[c as usize] > 0)
            .map(|&c| {
                (
                    c.name().to_string(),
                    (1..=MAX_TRACE)
                        .map(|k| cv.context_accuracy(method, k, c).unwrap_or(0.0))
                        .collect(),
                )
            })
            .collect(),
        confusion_at_20: confusion.iter().map(|r| r.to_vec()).collect(),
    }
}

/// The demonstrations of one recording. Its own reader, not `DemoTable`: a recording may
/// carry text columns `DemoTable` does not know, and only the columns read here must parse.
fn read_demos(
    csv: &Path,
    recording: usize,
    need_scenario: bool,
    need_alpha: bool,
) -> anyhow::Result<Vec<DemoTicks>> {
    let text = read_csv_text(csv)?;
    let origin = csv.display().to_string();
    let mut r = CsvReader::new(&text, &origin)?;
    let col = |name: &str| r.column(name);
    let demo = col("demo")?;
    let t_s = col("t_s")?;
    let v = col("v_m_s")?;
    let w = col("w_rad_s")?;
    let dc = col("dc_m")?;
    let inv_dc = col("inv_dc_per_m")?;
    let theta_c = col("theta_c_rad")?;
    let beta = col("beta_rad")?;
    let alpha = if need_alpha {
        Some(col("alpha_rad")?)
    } else {
        None
    };
    let front = [
        col("sector_15_dmin_m")?,
        col("sector_00_dmin_m")?,
        col("sector_01_dmin_m")?,
    ];
    let scenario = if need_scenario {
        Some(r.column("scenario").context(
            "--scenario needs the `scenario` column (record with a world that has [[scenarios]] or with --label)",
        )?)
    } else {
        r.column("scenario").ok()
    };
    let mut demos: Vec<DemoTicks> = Vec::new();
    while r.next_row()? {
        let g = r.finite(demo)?;
        anyhow::ensure!(
            g >= 0.0 && g.fract() == 0.0,
            "{origin}:{}: column `demo`: {g} is not a demonstration number",
            r.line()
        );
        let label = match scenario {
            Some(c) if !r.text(c).is_empty() => {
                let text = r.text(c);
                Some(
                    Scenario::from_name(text).ok_or_else(|| CsvError::NotAScenario {
                        origin: origin.clone(),
                        line: r.line(),
                        value: text.to_string(),
                    })?,
                )
            }
            _ => None,
        };
        let tick = Tick {
            t_s: r.finite(t_s)?,
            v_m_s: r.finite(v)?,
            w_rad_s: r.finite(w)?,
            dc_m: r.optional(dc)?,
            inv_dc_per_m: r.optional(inv_dc)?,
            theta_c_rad: r.optional(theta_c)?,
            beta_rad: r.optional(beta)?,
            alpha_rad: alpha
                .map(|c| r.optional(c))
                .transpose()?
                .unwrap_or(f64::NAN),
            front_dmin_m: [
                r.optional(front[0])?,
                r.optional(front[1])?,
                r.optional(front[2])?,
            ],
            scenario: label,
        };
        match demos.last_mut() {
            Some(d) if d.demo == g as usize => d.ticks.push(tick),
            _ => demos.push(DemoTicks {
                recording,
                demo: g as usize,
                ticks: vec![tick],
            }),
        }
    }
    r.require_rows()?;
    Ok(demos)
}

/// Labels, cross-validates and writes the files.
pub fn train_context(job: &ContextTrainJob) -> anyhow::Result<ContextTrainSummary> {
    anyhow::ensure!(!job.csv.is_empty(), "no --csv given");
    job.rule.validate()?;
    job.matching.validate()?;
    let spec = TraceSpec::for_scenario(job.scenario, job.trace_alpha);
    let mut segments: Vec<Segment> = Vec::new();
    let (mut rows, mut demos) = (0usize, 0usize);
    for (i, csv) in job.csv.iter().enumerate() {
        for d in read_demos(csv, i, job.scenario.is_some(), spec.alpha)? {
            rows += d.ticks.len();
            demos += 1;
            segments.extend(
                job.rule
                    .segments(&d, spec)
                    .into_iter()
                    .filter(|s| job.scenario.is_none() || s.scenario == job.scenario),
            );
        }
    }
    let recordings: Vec<String> = job.csv.iter().map(|p| p.display().to_string()).collect();
    let scenario_note = job
        .scenario
        .map(|s| format!(" of scenario {s}"))
        .unwrap_or_default();
    anyhow::ensure!(
        segments.len() >= 2,
        "{}: {} context segment(s){scenario_note}; the cross-validation needs at least 2",
        recordings.join(", "),
        segments.len()
    );
    let file = ContextSetFile::new(
        job.scenario,
        spec,
        job.rule,
        job.matching,
        recordings.clone(),
        segments,
    );
    let dim = file.dim();
    let traces: Vec<(Context, &[f64])> = file
        .references
        .iter()
        .map(|s| (s.label, s.trace.as_slice()))
        .collect();
    let cv = add_one_more_cv(&traces, dim, &job.matching)?;
    let rnns = crate::learn::context::one_step_rnns(
        &file.references,
        dim,
        job.rnn_inputs == RnnInputs::Trace,
        1,
    );
    let mut file = file;
    file.run_trace_ticks = job.run_trace_ticks;
    let file = file.with_networks(&rnns)?;
    std::fs::create_dir_all(&job.out_dir)
        .with_context(|| format!("creating {}", job.out_dir.display()))?;
    let model = job.out_dir.join("context_set.json");
    file.save(&model)?;
    let plot = job.out_dir.join("context_cv.svg");
    let series = |m: Method, name: &str| {
        (
            name.to_string(),
            (1..=MAX_TRACE)
                .map(|k| (k as f64, cv.accuracy(m, k)))
                .collect(),
        )
    };
    CurvePlot {
        title: format!(
            "\"add one more\" CV, {} segments{scenario_note}",
            cv.queries()
        ),
        x_desc: "perceptual trace length (elements)".into(),
        y_desc: "context accuracy".into(),
        series: vec![series(Method::Dtw, "DTW"), series(Method::Lcss, "LCSS")],
    }
    .write_svg(&plot)?;
    let mut segments_per_context = BTreeMap::new();
    let mut mean_ticks_per_context = BTreeMap::new();
    for c in Context::ALL {
        let of: Vec<&Segment> = file.references.iter().filter(|s| s.label == c).collect();
        segments_per_context.insert(c.name().to_string(), of.len());
        if !of.is_empty() {
            mean_ticks_per_context.insert(
                c.name().to_string(),
                of.iter().map(|s| s.ticks as f64).sum::<f64>() / of.len() as f64,
            );
        }
    }
    let json = job.out_dir.join("context_cv.json");
    let summary = ContextTrainSummary {
        recordings,
        scenario: job.scenario,
        features: file.features.clone(),
        rule: job.rule,
        matching: job.matching,
        max_trace: MAX_TRACE,
        rows,
        demos,
        contexts: Context::ALL.iter().map(|c| c.name().to_string()).collect(),
        segments: file.references.len(),
        segments_per_context,
        mean_ticks_per_context,
        dtw: method_report(&cv, Method::Dtw),
        lcss: method_report(&cv, Method::Lcss),
        rnn: rnns,
        model: model.display().to_string(),
        plot: plot.display().to_string(),
        report: json.display().to_string(),
    };
    std::fs::write(&json, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    Ok(summary)
}

/// The printed table: per context its segments and the accuracy at lengths 1, 5, 10, 15,
/// 20 for DTW and LCSS, then all segments.
pub fn format_table(s: &ContextTrainSummary) -> String {
    let mut out = String::new();
    let head: Vec<String> = TABLE_LENGTHS.iter().map(|k| format!("{k:>5}")).collect();
    out += &format!(
        "{:<8}{:>9}   DTW accuracy at length{}   LCSS accuracy at length{}\n",
        "context",
        "segments",
        " ".repeat(head.len() * 5 - 22),
        " ".repeat(head.len() * 5 - 23)
    );
    out += &format!(
        "{:<8}{:>9}   {}   {}\n",
        "",
        "",
        head.join(""),
        head.join("")
    );
    let row = |acc: &[f64]| -> String {
        TABLE_LENGTHS
            .iter()
            .map(|&k| format!("{:>5.2}", acc[k - 1]))
            .collect()
    };
    for c in Context::ALL {
        let n = s.segments_per_context.get(c.name()).copied().unwrap_or(0);
        let (d, l) = match (
            s.dtw.accuracy_per_context.get(c.name()),
            s.lcss.accuracy_per_context.get(c.name()),
        ) {
            (Some(d), Some(l)) => (row(d), row(l)),
            _ => ("    —".repeat(5), "    —".repeat(5)),
        };
        out += &format!("{:<8}{n:>9}   {d}   {l}\n", c.name());
    }
    out += &format!(
        "{:<8}{:>9}   {}   {}\n",
        "all",
        s.segments,
        row(&s.dtw.accuracy),
        row(&s.lcss.accuracy)
    );
    out += &format!(
        "\ncontext RNN (next κ from the last {} elements; 60/20/20 by segment)\n{:<8}{:>9}{:>9}{:>8}{:>14}{:>11}\n",
        crate::learn::context::RNN_WINDOW,
        "context",
        "segments",
        "windows",
        "hidden",
        "test MSE",
        "test NMSE"
    );
    for r in &s.rnn {
        match (r.hidden(), r.test_mse, r.test_nmse) {
            (Some(h), Some(mse), Some(nmse)) => {
                out += &format!(
                    "{:<8}{:>9}{:>9}{:>8}{:>14.4}{:>11.3}\n",
                    r.context.name(),
                    r.segments,
                    r.samples,
                    h,
                    mse,
                    nmse
                )
            }
            _ => {
                out += &format!(
                    "{:<8}{:>9}{:>9}   none: {}\n",
                    r.context.name(),
                    r.segments,
                    r.samples,
                    r.note.as_deref().unwrap_or("")
                )
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "demo,t_s,v_m_s,w_rad_s,dc_m,inv_dc_per_m,theta_c_rad,beta_rad,sector_15_dmin_m,sector_00_dmin_m,sector_01_dmin_m,scenario";

    /// Two demonstrations, each 10 ticks straight then 10 turning left near an obstacle.
    fn csv_text(scenario: &str) -> String {
        let mut s = String::from(HEADER) + "\n";
        for demo in 0..3 {
            for i in 0..20 {
                let (w, dc) = if i < 10 { (0.0, 3.0) } else { (0.3, 0.8) };
                s += &format!(
                    "{demo},{:.1},0.3,{w},{dc},{},0.1,0.0,3,3,3,{scenario}\n",
                    i as f64 * 0.1,
                    1.0 / dc
                );
            }
        }
        s
    }

    fn job(dir: &Path, csv: PathBuf, scenario: Option<Scenario>) -> ContextTrainJob {
        ContextTrainJob {
            csv: vec![csv],
            scenario,
            rule: LabelRule::default(),
            matching: MatchParams::default(),
            rnn_inputs: RnnInputs::Trace,
            trace_alpha: false,
            run_trace_ticks: crate::learn::context::RUN_TRACE_TICKS,
            out_dir: dir.join("out"),
        }
    }

    /// A small recording trains end to end: 6 segments (3 S, 3 OL), the files written and
    /// the model loadable; each query's own kind is its nearest.
    #[test]
    fn trains_on_a_small_recording_and_writes_the_files() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("r.csv");
        std::fs::write(&csv, csv_text("corridor")).unwrap();
        let s = train_context(&job(dir.path(), csv, Some(Scenario::Corridor))).unwrap();
        assert_eq!((s.rows, s.demos, s.segments), (60, 3, 6));
        assert_eq!(s.segments_per_context["S"], 3);
        assert_eq!(s.segments_per_context["OL"], 3);
        assert_eq!(s.features.len(), 4);
        assert_eq!(s.dtw.accuracy[MAX_TRACE - 1], 1.0);
        assert_eq!(s.lcss.accuracy[MAX_TRACE - 1], 1.0);
        let set = ContextSetFile::load(&dir.path().join("out/context_set.json")).unwrap();
        assert_eq!(set.references.len(), 6);
        assert!(dir.path().join("out/context_cv.svg").exists());
        let table = format_table(&s);
        assert!(table.contains("\nOL              3    1.00"), "{table}");
    }

    #[test]
    fn bad_input_names_the_column_or_the_value() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("r.csv");
        std::fs::write(&csv, csv_text("hallway")).unwrap();
        let e = format!(
            "{:#}",
            train_context(&job(dir.path(), csv.clone(), None)).unwrap_err()
        );
        assert!(
            e.contains("r.csv:2: column `scenario`: \"hallway\" is not a scenario"),
            "{e}"
        );
        let text = csv_text("open").replace(",theta_c_rad,", ",theta_x,");
        std::fs::write(&csv, text).unwrap();
        let e = format!(
            "{:#}",
            train_context(&job(dir.path(), csv.clone(), None)).unwrap_err()
        );
        assert!(e.contains("no column named \"theta_c_rad\""), "{e}");
        let text = csv_text("open").replace(",scenario", ",label");
        std::fs::write(&csv, text).unwrap();
        let e = format!(
            "{:#}",
            train_context(&job(dir.path(), csv.clone(), Some(Scenario::Open))).unwrap_err()
        );
        assert!(e.contains("--scenario needs the `scenario` column"), "{e}");
        // Without --scenario the column may be absent.
        assert!(train_context(&job(dir.path(), csv.clone(), None)).is_ok());
        std::fs::write(&csv, csv_text("open")).unwrap();
        let e = format!(
            "{:#}",
            train_context(&job(dir.path(), csv, Some(Scenario::Cluttered))).unwrap_err()
        );
        assert!(
            e.contains("0 context segment(s) of scenario cluttered"),
            "{e}"
        );
    }
}
