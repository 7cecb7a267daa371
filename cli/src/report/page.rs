//! `hugs report`: a run's figures (the paper's Fig. 3 and the factory's own) as SVG plots in an
//! `index.html`, with the same numbers as tables, in HTML and in `report.md`.
//!
//! Everything is read from the run directory: the statistics of every committed job and when it
//! was committed (the ledger), the scenes' scales (the catalog) and the rows' outcomes (the
//! committed shards). The run need not be finished: a report of a running or crashed run shows
//! what is committed.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use anyhow::{Context as _, bail, ensure};
use clap::Args;
use hugs_coordinator::ledger::Ledger;
use hugs_dataset::{RunDir, aggregate, bin_um, read_catalog, read_grasps};
use hugs_schemas::{ContactMode, FailureReason, Real, StatsRow};

use super::plots;

/// `hugs report`'s arguments.
#[derive(Args, Debug)]
pub struct ReportArgs {
    /// The run directory (written by `hugs run` or `hugs coordinator`).
    pub run: PathBuf,
    /// Further run directories drawn beside it, one line each.
    #[arg(long, num_args = 1..)]
    pub compare: Vec<PathBuf>,
    /// Where `index.html`, `report.md` and `plots/` go (created; files of an earlier report there
    /// are replaced).
    #[arg(long)]
    pub out: PathBuf,
}

/// One run's numbers, as the report draws them.
pub struct RunFigures {
    /// The name the plots and tables give the run (its directory's name).
    pub label: String,
    /// The directory.
    pub dir: PathBuf,
    /// The run's id.
    pub run_id: String,
    /// Per (mode, scale bin): the committed jobs' statistics merged (what `stats/summary.parquet`
    /// holds once the run is finished).
    pub summary: Vec<StatsRow>,
    /// Scenes with rows, per scale bin (µm).
    pub scenes: BTreeMap<i64, u64>,
    /// Per (mode, scale bin in µm): rows per outcome ([`OUTCOMES`]).
    pub outcomes: BTreeMap<(ContactMode, i64), [u64; OUTCOMES.len()]>,
    /// Per committed job in commit order: minutes since the run was created, attempts and
    /// validated grasps committed so far (empty where the ledger recorded no commit times).
    pub timeline: Vec<(Real, u64, u64)>,
    /// Jobs committed and in the run.
    pub jobs: (u64, u64),
}

/// What became of an attempt: validated, a failure reason, failed without a reason, or not
/// lift-tested.
pub const OUTCOMES: [&str; 11] = [
    "validated",
    "initial-penetration",
    "self-collision",
    "dropped",
    "slipped",
    "rotated",
    "unstable",
    "invalid-input",
    "no-contact",
    "failed",
    "not-simulated",
];

fn outcome_index(success: Option<bool>, reason: Option<FailureReason>) -> usize {
    match (success, reason) {
        (Some(true), _) => 0,
        (Some(false), Some(r)) => 1 + FailureReason::ALL.iter().position(|x| *x == r).unwrap_or(8),
        (Some(false), None) => OUTCOMES.len() - 2,
        (None, _) => OUTCOMES.len() - 1,
    }
}

impl RunFigures {
    /// Reads the run at `dir`.
    pub fn read(dir: &Path) -> anyhow::Result<RunFigures> {
        let run = RunDir::new(dir);
        let ledger_path = dir.join("ledger.sqlite");
        ensure!(
            ledger_path.is_file(),
            "{} is not a run directory: it has no ledger.sqlite (a run in a bucket: report its --state-dir after \
             copying the bucket's grasps/ into it)",
            dir.display()
        );
        let ledger = Ledger::open_existing(&ledger_path)?;
        let run_id = ledger.run_id()?;
        let committed = ledger.committed()?;
        let total = ledger.counts()?.total();
        let catalog = read_catalog(&run.catalog())?;
        let scale: BTreeMap<&str, Real> =
            catalog.iter().map(|s| (s.scene_id.as_str(), s.half_diagonal)).collect();

        let summary = aggregate(&run_id, committed.iter().flat_map(|j| &j.record.stats));
        let mut outcomes: BTreeMap<(ContactMode, i64), [u64; OUTCOMES.len()]> = BTreeMap::new();
        let mut scene_ids: BTreeSet<String> = BTreeSet::new();
        for job in &committed {
            let shard = inside(dir, &job.record.shard_path)
                .with_context(|| format!("job {}: the ledger's shard path", job.job_id))?;
            let (rows, _) = read_grasps(&shard).with_context(|| {
                format!("job {}: reading its committed shard {}", job.job_id, shard.display())
            })?;
            for r in &rows {
                let bin = bin_um(scale.get(r.scene_id.as_str()).copied().unwrap_or(0.0));
                outcomes.entry((r.mode, bin)).or_insert([0; OUTCOMES.len()])
                    [outcome_index(r.success, r.failure_reason)] += 1;
                if !scene_ids.contains(&r.scene_id) {
                    scene_ids.insert(r.scene_id.clone());
                }
            }
        }
        let mut scenes: BTreeMap<i64, u64> = BTreeMap::new();
        for id in &scene_ids {
            *scenes.entry(bin_um(scale.get(id.as_str()).copied().unwrap_or(0.0))).or_default() += 1;
        }

        let mut times: Vec<(u64, u64, u64)> = committed
            .iter()
            .filter_map(|j| {
                let (a, v) =
                    j.record.stats.iter().fold((0, 0), |(a, v), s| (a + s.attempts, v + s.validated));
                j.committed_ms.map(|t| (t, a, v))
            })
            .collect();
        times.sort_unstable();
        let start = ledger.created_ms()?.or(times.first().map(|t| t.0)).unwrap_or(0);
        let (mut att, mut val) = (0, 0);
        let timeline = times
            .iter()
            .map(|&(t, a, v)| {
                att += a;
                val += v;
                (t.saturating_sub(start) as Real / 60_000.0, att, val)
            })
            .collect();

        let label = dir
            .canonicalize()
            .ok()
            .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| dir.display().to_string());
        Ok(RunFigures {
            label,
            dir: dir.to_path_buf(),
            run_id,
            summary,
            scenes,
            outcomes,
            timeline,
            jobs: (committed.len() as u64, total),
        })
    }

    /// The summary row of (mode, bin), if the run has one.
    pub fn cell(&self, mode: ContactMode, bin: i64) -> Option<&StatsRow> {
        self.summary.iter().find(|r| r.mode == mode && bin_um(r.scale_bin_m) == bin)
    }

    /// Scenes of scale bin `bin` with rows.
    pub fn scenes_in(&self, bin: i64) -> u64 {
        self.scenes.get(&bin).copied().unwrap_or(0)
    }

    /// The run's totals per mode: (attempts, converged, validated).
    pub fn per_mode(&self, mode: ContactMode) -> Option<(u64, u64, u64)> {
        let rows: Vec<&StatsRow> = self.summary.iter().filter(|r| r.mode == mode).collect();
        (!rows.is_empty()).then(|| {
            rows.iter().fold((0, 0, 0), |(a, c, v), r| (a + r.attempts, c + r.converged, v + r.validated))
        })
    }
}

/// A path the ledger names, inside the run directory (a relative path with no `..`).
fn inside(dir: &Path, rel: &str) -> anyhow::Result<PathBuf> {
    let p = Path::new(rel);
    if p.components().any(|c| !matches!(c, Component::Normal(_))) {
        bail!("`{rel}` is not a path inside the run directory");
    }
    Ok(dir.join(p))
}

/// The runs' modes and scale bins (µm), in order.
pub fn axes(runs: &[RunFigures]) -> (Vec<ContactMode>, Vec<i64>) {
    let mut modes: Vec<ContactMode> = runs.iter().flat_map(|r| r.summary.iter().map(|s| s.mode)).collect();
    modes.sort_unstable();
    modes.dedup();
    let mut bins: Vec<i64> =
        runs.iter().flat_map(|r| r.summary.iter().map(|s| bin_um(s.scale_bin_m))).collect();
    bins.sort_unstable();
    bins.dedup();
    (modes, bins)
}

/// `hugs report`.
pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    let mut runs = Vec::new();
    for dir in std::iter::once(&args.run).chain(&args.compare) {
        runs.push(RunFigures::read(dir).with_context(|| format!("reading the run at {}", dir.display()))?);
    }
    // Two runs in directories of the same name are told apart by their place on the command line.
    for i in 0..runs.len() {
        if runs.iter().filter(|r| r.label == runs[i].label).count() > 1 {
            runs[i].label = format!("{} ({})", runs[i].label, i + 1);
        }
    }
    ensure!(runs.iter().any(|r| !r.summary.is_empty()), "no run has a committed job yet: nothing to report");
    let plots_dir = args.out.join("plots");
    std::fs::create_dir_all(&plots_dir).with_context(|| format!("creating {}", plots_dir.display()))?;
    let figures = plots::draw_all(&runs)?;
    for (name, svg) in &figures {
        let path = plots_dir.join(name);
        std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
    }
    let tables = tables(&runs);
    let html = html(&runs, &figures, &tables);
    let index = args.out.join("index.html");
    std::fs::write(&index, html).with_context(|| format!("writing {}", index.display()))?;
    let md = markdown(&runs, &figures, &tables);
    std::fs::write(args.out.join("report.md"), md)
        .with_context(|| format!("writing {}", args.out.join("report.md").display()))?;
    println!("report: {} ({} plots; the same tables in report.md)", index.display(), figures.len());
    Ok(())
}

/// A table of the report, rendered in HTML and Markdown alike.
pub struct Table {
    /// The element id in `index.html`.
    pub id: String,
    /// Its heading.
    pub title: String,
    /// Column keys (the `data-col` of each cell) and headers.
    pub columns: Vec<(&'static str, String)>,
    /// Rows: `data-*` attributes of the row, then one cell per column.
    pub rows: Vec<(Attrs, Vec<String>)>,
}

/// The `data-*` attributes of a table row: (name after `data-`, value).
pub type Attrs = Vec<(&'static str, String)>;

fn pct(num: u64, den: u64) -> String {
    if den == 0 { "-".into() } else { format!("{:.1}", 100.0 * num as Real / den as Real) }
}

fn per(num: u64, den: u64) -> String {
    if den == 0 { "-".into() } else { format!("{:.2}", num as Real / den as Real) }
}

fn cm(bin: i64) -> String {
    format!("{:.1}", bin as Real / 1e4)
}

/// Every table of the report: per run, the summary per mode × bin (Fig. 3's numbers), the
/// outcomes per mode × bin, converged against validated per mode; and the runs' throughput.
pub fn tables(runs: &[RunFigures]) -> Vec<Table> {
    let (modes, bins) = axes(runs);
    let mut out = Vec::new();
    for (i, run) in runs.iter().enumerate() {
        let mut summary = Table {
            id: format!("summary-{i}"),
            title: format!("{}: per contact mode and half-diagonal", run.label),
            columns: vec![
                ("mode", "mode".into()),
                ("bin_cm", "half-diagonal (cm)".into()),
                ("scenes", "scenes".into()),
                ("budget", "budget".into()),
                ("attempts", "attempts".into()),
                ("converged", "converged".into()),
                ("validated", "validated".into()),
                ("success_pct", "success (%)".into()),
                ("budget_per_scene", "budget / scene".into()),
                ("validated_per_scene", "validated / scene".into()),
                ("pose_diversity", "pose diversity".into()),
            ],
            rows: Vec::new(),
        };
        for &mode in &modes {
            for &bin in &bins {
                let Some(c) = run.cell(mode, bin) else { continue };
                let scenes = run.scenes_in(bin);
                summary.rows.push((
                    vec![("mode", mode.name().into()), ("bin-um", bin.to_string())],
                    vec![
                        mode.name().into(),
                        cm(bin),
                        scenes.to_string(),
                        c.budget.to_string(),
                        c.attempts.to_string(),
                        c.converged.to_string(),
                        c.validated.to_string(),
                        pct(c.validated, c.attempts),
                        per(c.budget, scenes),
                        per(c.validated, scenes),
                        c.pose_diversity.map_or("-".into(), |d| format!("{d:.3}")),
                    ],
                ));
            }
        }
        out.push(summary);

        let mut columns = vec![("mode", "mode".into()), ("bin_cm", "half-diagonal (cm)".into())];
        columns.extend(OUTCOMES.iter().map(|o| (*o, o.to_string())));
        let mut outcomes = Table {
            id: format!("outcomes-{i}"),
            title: format!("{}: attempts by outcome", run.label),
            columns,
            rows: Vec::new(),
        };
        for ((mode, bin), counts) in &run.outcomes {
            let mut cells = vec![mode.name().to_string(), cm(*bin)];
            cells.extend(counts.iter().map(u64::to_string));
            outcomes.rows.push((vec![("mode", mode.name().into()), ("bin-um", bin.to_string())], cells));
        }
        out.push(outcomes);

        let mut conv = Table {
            id: format!("converged-{i}"),
            title: format!("{}: converged and validated per mode", run.label),
            columns: vec![
                ("mode", "mode".into()),
                ("attempts", "attempts".into()),
                ("converged", "converged".into()),
                ("validated", "validated".into()),
                ("converged_pct", "converged (%)".into()),
                ("validated_pct", "validated (%)".into()),
            ],
            rows: Vec::new(),
        };
        for &mode in &modes {
            let Some((a, c, v)) = run.per_mode(mode) else { continue };
            conv.rows.push((
                vec![("mode", mode.name().into())],
                vec![mode.name().into(), a.to_string(), c.to_string(), v.to_string(), pct(c, a), pct(v, a)],
            ));
        }
        out.push(conv);
    }
    let mut through = Table {
        id: "throughput".into(),
        title: "Throughput".into(),
        columns: vec![
            ("run", "run".into()),
            ("jobs", "jobs committed".into()),
            ("attempts", "attempts".into()),
            ("validated", "validated".into()),
            ("minutes", "minutes to the last commit".into()),
            ("attempts_per_min", "attempts / min".into()),
            ("validated_per_min", "validated / min".into()),
        ],
        rows: Vec::new(),
    };
    for run in runs {
        let (att, val): (u64, u64) =
            run.summary.iter().fold((0, 0), |(a, v), r| (a + r.attempts, v + r.validated));
        let minutes = run.timeline.last().map(|t| t.0);
        let rate =
            |n: u64| minutes.filter(|m| *m > 0.0).map_or("-".into(), |m| format!("{:.1}", n as Real / m));
        through.rows.push((
            vec![("run", run.label.clone())],
            vec![
                run.label.clone(),
                format!("{} of {}", run.jobs.0, run.jobs.1),
                att.to_string(),
                val.to_string(),
                minutes.map_or("-".into(), |m| format!("{m:.2}")),
                rate(att),
                rate(val),
            ],
        ));
    }
    out.push(through);
    out
}

/// Escapes text for HTML.
fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

fn html(runs: &[RunFigures], figures: &[(String, String)], tables: &[Table]) -> String {
    let mut h = String::new();
    let title =
        format!("HUGS report: {}", runs.iter().map(|r| r.label.as_str()).collect::<Vec<_>>().join(", "));
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<link rel=\"icon\" href=\"data:,\">\n<title>{}</title>\n<style>\n\
         body {{ font-family: sans-serif; margin: 2em auto; max-width: 72em; color: #222; }}\n\
         img {{ display: block; max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0 1.5em; }}\n\
         table {{ border-collapse: collapse; margin: 0.5em 0 2em; font-size: 0.9em; }}\n\
         th, td {{ border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }}\n\
         th:first-child, td:first-child {{ text-align: left; }}\n\
         </style>\n</head>\n<body>\n<h1>{}</h1>\n",
        esc(&title),
        esc(&title)
    );
    h.push_str("<ul>\n");
    for r in runs {
        let _ = writeln!(
            h,
            "<li><b>{}</b>: run <code>{}</code> in <code>{}</code>, {} of {} jobs committed</li>",
            esc(&r.label),
            esc(&r.run_id),
            esc(&r.dir.display().to_string()),
            r.jobs.0,
            r.jobs.1
        );
    }
    h.push_str("</ul>\n");
    for (name, _) in figures {
        let (heading, what) = plots::caption(name);
        let _ = writeln!(
            h,
            "<h2>{}</h2>\n<p>{}</p>\n<img src=\"plots/{}\" alt=\"{}\">",
            esc(heading),
            esc(what),
            esc(name),
            esc(heading)
        );
    }
    for t in tables {
        let _ = writeln!(h, "<h2>{}</h2>\n<table id=\"{}\">\n<tr>", esc(&t.title), esc(&t.id));
        for (_, head) in &t.columns {
            let _ = write!(h, "<th>{}</th>", esc(head));
        }
        h.push_str("</tr>\n");
        for (attrs, cells) in &t.rows {
            h.push_str("<tr");
            for (k, v) in attrs {
                let _ = write!(h, " data-{}=\"{}\"", k, esc(v));
            }
            h.push('>');
            for ((key, _), cell) in t.columns.iter().zip(cells) {
                let _ = write!(h, "<td data-col=\"{}\">{}</td>", key, esc(cell));
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</table>\n");
    }
    h.push_str("</body>\n</html>\n");
    h
}

fn markdown(runs: &[RunFigures], figures: &[(String, String)], tables: &[Table]) -> String {
    let mut m = String::new();
    let _ = writeln!(m, "# HUGS report\n");
    for r in runs {
        let _ = writeln!(
            m,
            "- **{}**: run `{}` in `{}`, {} of {} jobs committed",
            r.label,
            r.run_id,
            r.dir.display(),
            r.jobs.0,
            r.jobs.1
        );
    }
    m.push('\n');
    for (name, _) in figures {
        let (heading, what) = plots::caption(name);
        let _ = writeln!(m, "## {heading}\n\n{what}\n\n![{heading}](plots/{name})\n");
    }
    for t in tables {
        let _ = writeln!(m, "## {}\n", t.title);
        let heads: Vec<&str> = t.columns.iter().map(|c| c.1.as_str()).collect();
        let _ = writeln!(m, "| {} |", heads.join(" | "));
        let _ = writeln!(m, "|{}", "---|".repeat(heads.len()));
        for (_, cells) in &t.rows {
            let cells: Vec<String> = cells.iter().map(|c| c.replace('|', "\\|")).collect();
            let _ = writeln!(m, "| {} |", cells.join(" | "));
        }
        m.push('\n');
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_outcomes_name_every_failure_reason_in_order() {
        for (i, r) in FailureReason::ALL.iter().enumerate() {
            assert_eq!(OUTCOMES[1 + i], r.name());
            assert_eq!(outcome_index(Some(false), Some(*r)), 1 + i);
        }
        assert_eq!(OUTCOMES.len(), FailureReason::ALL.len() + 3);
        assert_eq!(OUTCOMES[outcome_index(Some(true), None)], "validated");
        assert_eq!(OUTCOMES[outcome_index(Some(false), None)], "failed");
        assert_eq!(OUTCOMES[outcome_index(None, None)], "not-simulated");
    }

    #[test]
    fn shard_paths_stay_inside_the_run_directory() {
        let dir = Path::new("/runs/a");
        assert_eq!(
            inside(dir, "grasps/part-job-000001.parquet").expect("inside"),
            dir.join("grasps/part-job-000001.parquet")
        );
        for bad in ["/etc/passwd", "../b/grasps/x.parquet", "grasps/../../x", "./x"] {
            assert!(inside(dir, bad).is_err(), "{bad}");
        }
    }
}
