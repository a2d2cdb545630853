//! `omnipilot train ann`: a feedforward network learned from chosen input and output
//! columns of a CSV (`learn::fit::fit_ann`: Levenberg–Marquardt, one network per hidden
//! size, the lowest test NMSE kept), written as a model file.

use std::path::Path;

use anyhow::{Context, Result};

use crate::learn::ann::LmConfig;
use crate::learn::dataset::read_csv;
use crate::learn::fit::{fit_ann, AnnTrainReport};
use crate::model_file::VersionedModel;
use crate::progress::Progress;

/// What `omnipilot train ann` reads and writes.
#[derive(Debug, Clone)]
pub struct AnnTrainJob<'a> {
    pub csv: &'a Path,
    pub inputs: &'a [String],
    pub outputs: &'a [String],
    /// Trajectory-id column; without it, blank lines separate trajectories.
    pub group: Option<&'a str>,
    /// Hidden sizes tried (1..=9 in the thesis; N..=N for a fixed size).
    pub hidden: std::ops::RangeInclusive<usize>,
    pub out: &'a Path,
}

/// `omnipilot train ann`: reads the job's input and output columns, trains one network per
/// hidden size (Levenberg–Marquardt, `config`), writes the lowest-test-NMSE one to
/// `job.out`. `progress` sees one unit per hidden size trained.
pub fn train_ann_from_csv(
    job: &AnnTrainJob,
    config: &LmConfig,
    progress: &Progress,
) -> Result<AnnTrainReport> {
    let AnnTrainJob {
        csv,
        inputs,
        outputs,
        group,
        ref hidden,
        out,
    } = *job;
    // The dataset reader's "state" columns are the inputs, its "velocity" columns the outputs.
    let data = read_csv(csv, inputs, outputs, group).context("reading the data set")?;
    let (file, report) = fit_ann(&data, hidden.clone(), config, progress)
        .with_context(|| format!("training on {}", csv.display()))?;
    file.save(out).context("writing the model")?;
    Ok(report)
}
