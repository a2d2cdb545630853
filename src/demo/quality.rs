//! The quality of a demonstration (thesis §4.3.2), per demonstration of a data set:
//! duration from the first to the last command, the number of commands (changes of the
//! commanded turn rate on the wire, whole degrees per second as RVEL carries it), the mean
//! translational velocity, the mean and the variance of the curvature κ = ω/v of the
//! executed trajectory, and its smoothness SNR = mean(κ)/std(κ) (larger: smoother).
//!
//! A command is "issued" on a tick whose (v, ω) is not (0, 0); κ is taken over the ticks
//! moving faster than [`MIN_SPEED_FOR_CURVATURE_M_S`] (at rest the ratio says nothing).
//! `omnipilot demo-quality --csv F` prints the table; `--json` prints it as JSON.

use serde::Serialize;

use crate::learn::behavior::DemoTable;

/// Ticks slower than this (m/s) do not enter the curvature statistics.
pub const MIN_SPEED_FOR_CURVATURE_M_S: f64 = 0.05;

/// The §4.3.2 measures of one demonstration.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DemoQuality {
    /// The demonstration id (`file#demo`).
    pub demo: String,
    pub ticks: usize,
    /// From the first to the last tick with a non-zero command (s); 0 if there is none.
    pub duration_s: f64,
    /// Changes of the commanded ω in whole °/s between consecutive ticks.
    pub commands: usize,
    pub mean_v_m_s: f64,
    /// Over the moving ticks; `None` when fewer than two ticks move.
    pub mean_kappa_per_m: Option<f64>,
    pub var_kappa_per_m2: Option<f64>,
    /// mean(κ)/std(κ); `None` when κ is constant or undefined.
    pub smoothness_snr: Option<f64>,
}

/// The measures of every demonstration in `table`, in the order they first appear.
pub fn demo_quality(table: &DemoTable) -> anyhow::Result<Vec<DemoQuality>> {
    let (t_col, v_col, w_col) = (
        table.column("t_s")?,
        table.column("v_m_s")?,
        table.column("w_rad_s")?,
    );
    let mut order: Vec<&str> = Vec::new();
    for d in &table.demo {
        if order.last() != Some(&d.as_str()) && !order.contains(&d.as_str()) {
            order.push(d);
        }
    }
    Ok(order
        .into_iter()
        .map(|demo| {
            let rows: Vec<&Vec<f64>> = table
                .rows
                .iter()
                .zip(&table.demo)
                .filter(|(_, d)| d.as_str() == demo)
                .map(|(r, _)| r)
                .collect();
            measure(demo, &rows, t_col, v_col, w_col)
        })
        .collect())
}

fn measure(demo: &str, rows: &[&Vec<f64>], t: usize, v: usize, w: usize) -> DemoQuality {
    let issued: Vec<f64> = rows
        .iter()
        .filter(|r| r[v] != 0.0 || r[w] != 0.0)
        .map(|r| r[t])
        .collect();
    let duration_s = match (issued.first(), issued.last()) {
        (Some(a), Some(b)) => b - a,
        _ => 0.0,
    };
    let wire_deg_s = |r: &Vec<f64>| r[w].to_degrees().round();
    let commands = rows
        .windows(2)
        .filter(|p| wire_deg_s(p[0]) != wire_deg_s(p[1]))
        .count();
    let n = rows.len().max(1) as f64;
    let mean_v_m_s = rows.iter().map(|r| r[v]).sum::<f64>() / n;
    let kappa: Vec<f64> = rows
        .iter()
        .filter(|r| r[v].abs() > MIN_SPEED_FOR_CURVATURE_M_S)
        .map(|r| r[w] / r[v])
        .collect();
    let (mean_kappa_per_m, var_kappa_per_m2, smoothness_snr) = if kappa.len() >= 2 {
        let k = kappa.len() as f64;
        let mean = kappa.iter().sum::<f64>() / k;
        let var = kappa.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / k;
        let snr = (var > 0.0).then(|| mean / var.sqrt());
        (Some(mean), Some(var), snr)
    } else {
        (None, None, None)
    };
    DemoQuality {
        demo: demo.to_string(),
        ticks: rows.len(),
        duration_s,
        commands,
        mean_v_m_s,
        mean_kappa_per_m,
        var_kappa_per_m2,
        smoothness_snr,
    }
}

/// The table `omnipilot demo-quality` prints.
pub fn format_table(q: &[DemoQuality]) -> String {
    let opt = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.4}"));
    let mut s = format!(
        "{:<28} {:>6} {:>9} {:>8} {:>9} {:>11} {:>12} {:>9}\n",
        "demo", "ticks", "duration", "commands", "mean_v", "mean_kappa", "var_kappa", "SNR"
    );
    s += &format!(
        "{:<28} {:>6} {:>9} {:>8} {:>9} {:>11} {:>12} {:>9}\n",
        "", "", "s", "", "m/s", "1/m", "1/m²", ""
    );
    for d in q {
        s += &format!(
            "{:<28} {:>6} {:>9.2} {:>8} {:>9.4} {:>11} {:>12} {:>9}\n",
            d.demo,
            d.ticks,
            d.duration_s,
            d.commands,
            d.mean_v_m_s,
            opt(d.mean_kappa_per_m),
            opt(d.var_kappa_per_m2),
            opt(d.smoothness_snr)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two demonstrations with hand-computed measures: a still start, then two different
    /// arcs; the second never moves.
    #[test]
    fn measures_match_a_hand_computation() {
        let csv = "demo,t_s,v_m_s,w_rad_s\n\
                   0,0.0,0,0\n\
                   0,0.1,0.2,0.1\n\
                   0,0.2,0.2,0.1\n\
                   0,0.3,0.4,0.4\n\
                   0,0.4,0,0\n\
                   1,0.0,0,0\n\
                   1,0.1,0,0.5\n";
        let table = DemoTable::parse(csv, "q.csv").unwrap();
        let q = demo_quality(&table).unwrap();
        assert_eq!(q.len(), 2);
        let a = &q[0];
        assert_eq!(a.demo, "q.csv#0");
        assert_eq!(a.ticks, 5);
        assert!((a.duration_s - 0.2).abs() < 1e-12);
        // ω in whole °/s: 0, 6, 6, 23, 0 → three changes.
        assert_eq!(a.commands, 3);
        assert!((a.mean_v_m_s - 0.16).abs() < 1e-12);
        // κ = 0.5, 0.5, 1.0: mean 2/3, variance ((1/6)²·2 + (1/3)²)/3 = 1/18.
        let mean = 2.0 / 3.0;
        let var = 1.0 / 18.0;
        assert!((a.mean_kappa_per_m.unwrap() - mean).abs() < 1e-12);
        assert!((a.var_kappa_per_m2.unwrap() - var).abs() < 1e-12);
        assert!((a.smoothness_snr.unwrap() - mean / var.sqrt()).abs() < 1e-12);
        let b = &q[1];
        assert_eq!((b.ticks, b.commands), (2, 1));
        assert_eq!(b.duration_s, 0.0);
        assert_eq!(b.mean_kappa_per_m, None);
        assert!(format_table(&q).contains("q.csv#1"));
    }
}
