//! `hugs report` in a real browser: two real runs, their report opened by Debian's Chromium
//! (headless) from a server on loopback; every plot must load and have content, nothing the page
//! asks for may be missing, and the numbers of its tables must be those of `stats/summary.parquet`
//! (read by pyarrow) and of the grasp files.
//!
//! Where Chromium is missing and apt-get cannot install it, the test says so loudly and skips.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hugs_e2e::{bin, python_check};

fn loud(text: &str) {
    let _ = writeln!(std::io::stderr(), "\n======== {text} ========\n");
}

/// Debian's Chromium, installed when missing (None, with a loud message, when it cannot be).
fn chromium() -> Option<PathBuf> {
    let path = PathBuf::from("/usr/bin/chromium");
    if path.exists() {
        return Some(path);
    }
    let apt = |args: &[&str]| {
        Command::new("apt-get")
            .args(args)
            .env("DEBIAN_FRONTEND", "noninteractive")
            .output()
            .is_ok_and(|o| o.status.success())
    };
    let installed = apt(&["install", "-y", "-q", "--no-install-recommends", "chromium"])
        || (apt(&["update", "-q"]) && apt(&["install", "-y", "-q", "--no-install-recommends", "chromium"]));
    if installed && path.exists() {
        Some(path)
    } else {
        loud("SKIPPED: tests/report.rs: Chromium is missing and `apt-get install chromium` failed");
        None
    }
}

/// The paths a [`serve`] server was asked for, with the status it answered.
type Requests = Arc<Mutex<Vec<(String, u16)>>>;

/// A static file server on loopback for `root`, plus `extra` pages held in memory; it records
/// every path asked for with its status. Serves until the process ends (the test's own thread).
fn serve(root: PathBuf, extra: BTreeMap<String, String>) -> (u16, Requests) {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind loopback");
    let port = listener.local_addr().expect("addr").port();
    let log = Arc::new(Mutex::new(Vec::new()));
    let seen = log.clone();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let _ = stream.set_read_timeout(Some(Duration::from_secs(10)));
            let mut line = String::new();
            let mut reader = BufReader::new(stream.try_clone().expect("clone stream"));
            if reader.read_line(&mut line).is_err() {
                continue;
            }
            // The headers, up to the blank line.
            let mut h = String::new();
            while reader.read_line(&mut h).is_ok_and(|n| n > 2) {
                h.clear();
            }
            let path = line.split_whitespace().nth(1).unwrap_or("/").to_string();
            let rel = path.trim_start_matches('/').split('?').next().unwrap_or("").to_string();
            let body: Option<Vec<u8>> = match extra.get(&rel) {
                Some(page) => Some(page.clone().into_bytes()),
                None if !rel.split('/').any(|c| c == ".." || c.is_empty()) => {
                    std::fs::read(root.join(&rel)).ok()
                }
                None => None,
            };
            let kind = match rel.rsplit('.').next() {
                Some("html") => "text/html; charset=utf-8",
                Some("svg") => "image/svg+xml",
                _ => "application/octet-stream",
            };
            let status = if body.is_some() { 200 } else { 404 };
            seen.lock().expect("log").push((rel, status));
            let body = body.unwrap_or_default();
            let head = format!(
                "HTTP/1.1 {status} {}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                if status == 200 { "OK" } else { "Not Found" },
                body.len()
            );
            let _ = stream.write_all(head.as_bytes());
            let _ = stream.write_all(&body);
        }
    });
    (port, log)
}

/// The page Chromium opens: it loads the report in a frame (same origin), draws every image on a
/// canvas and counts the pixels that are not white, reads every table cell, and writes it all
/// as JSON into `<pre id="result">`.
const CHECK: &str = r#"<!DOCTYPE html>
<html><head><link rel="icon" href="data:,"></head><body><pre id="result">pending</pre>
<iframe id="f" src="report/index.html" width="1200" height="800"></iframe>
<script>
const out = document.getElementById('result');
window.onerror = (m) => { out.textContent = 'error: ' + m; };
document.getElementById('f').onload = async () => {
  const doc = document.getElementById('f').contentDocument;
  const images = [];
  for (const img of doc.images) {
    try { await img.decode(); } catch (e) {}
    const r = { src: img.getAttribute('src'), width: img.naturalWidth, height: img.naturalHeight };
    if (img.naturalWidth > 0) {
      const c = document.createElement('canvas');
      c.width = img.naturalWidth; c.height = img.naturalHeight;
      const g = c.getContext('2d');
      g.fillStyle = '#fff'; g.fillRect(0, 0, c.width, c.height);
      g.drawImage(img, 0, 0);
      const px = g.getImageData(0, 0, c.width, c.height).data;
      let ink = 0; const colours = new Set();
      for (let i = 0; i < px.length; i += 4) {
        if (px[i] < 245 || px[i + 1] < 245 || px[i + 2] < 245) ink++;
        if (colours.size < 64) colours.add((px[i] << 16) | (px[i + 1] << 8) | px[i + 2]);
      }
      r.ink = ink / (c.width * c.height); r.colours = colours.size;
    }
    images.push(r);
  }
  const tables = {};
  for (const t of doc.querySelectorAll('table')) {
    tables[t.id] = [...t.querySelectorAll('tr')].slice(1).map(tr => {
      const cells = {};
      for (const td of tr.querySelectorAll('td')) cells[td.dataset.col] = td.textContent;
      return { mode: tr.dataset.mode || null, bin_um: tr.dataset.binUm || null, cells };
    });
  }
  out.textContent = JSON.stringify({ title: doc.title, images, tables });
};
</script></body></html>
"#;

fn run(out: &Path, prior: &str) {
    let o = Command::new(bin("hugs"))
        .args(["run", "--objects", "builtin:2", "--max-poses", "1", "--budget", "4", "--job-size", "2"])
        .args(["--workers", "2", "--prior", prior, "--out"])
        .arg(out)
        .output()
        .expect("hugs run");
    assert!(o.status.success(), "hugs run failed:\n{}", String::from_utf8_lossy(&o.stderr));
}

/// `stats/summary.parquet` of `run` by pyarrow: (mode, bin in µm) → [budget, attempts, converged,
/// validated, pose diversity or -1].
fn summary(run: &Path) -> BTreeMap<(String, i64), [f64; 5]> {
    let text = python_check(
        r#"
import sys, json, pyarrow.parquet as pq
t = pq.read_table(sys.argv[1] + '/stats/summary.parquet').to_pylist()
print(json.dumps([[r['mode'], round(r['scale_bin_m'] * 1e6), r['budget'], r['attempts'], r['converged'],
                   r['validated'], -1 if r['pose_diversity'] is None else r['pose_diversity']] for r in t]))
"#,
        &[run],
    );
    let rows: Vec<serde_json::Value> = serde_json::from_str(&text).expect("summary json");
    rows.iter()
        .map(|r| {
            let f = |i: usize| r[i].as_f64().expect("number");
            (
                (r[0].as_str().expect("mode").to_string(), r[1].as_i64().expect("bin")),
                [f(2), f(3), f(4), f(5), f(6)],
            )
        })
        .collect()
}

fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&#39;", "'")
        .replace("&amp;", "&")
}

#[test]
fn the_report_page_loads_in_a_browser_with_plots_and_the_summary_numbers() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let (a, b) = (tmp.path().join("multi"), tmp.path().join("fix"));
    run(&a, "heur-multi");
    run(&b, "heur-fix");
    let site = tmp.path().join("site");
    let report = site.join("report");
    let o = Command::new(bin("hugs"))
        .arg("report")
        .arg(&a)
        .arg("--compare")
        .arg(&b)
        .arg("--out")
        .arg(&report)
        .output()
        .expect("hugs report");
    assert!(o.status.success(), "hugs report failed:\n{}", String::from_utf8_lossy(&o.stderr));
    let plots: Vec<String> = {
        let mut v: Vec<String> = std::fs::read_dir(report.join("plots"))
            .expect("plots/")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(
        plots,
        [
            "budget.svg",
            "converged.svg",
            "diversity.svg",
            "outcomes-0.svg",
            "outcomes-1.svg",
            "success.svg",
            "throughput.svg"
        ]
    );
    let md = std::fs::read_to_string(report.join("report.md")).expect("report.md");
    for p in &plots {
        assert!(md.contains(&format!("(plots/{p})")), "report.md links {p}");
    }

    // Bad input: a directory that is not a run, named in the error.
    let bad = Command::new(bin("hugs"))
        .arg("report")
        .arg(tmp.path())
        .arg("--out")
        .arg(tmp.path().join("nothing"))
        .output()
        .expect("hugs report");
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(
        !bad.status.success()
            && err.contains("no ledger.sqlite")
            && err.contains(&tmp.path().display().to_string()),
        "{err}"
    );

    // The run moves: its shards name their meshes relative to themselves, say which joints the
    // lift test removes, and `hugs filter` replays a moved shard with the same verdicts.
    let moved = tmp.path().join("moved");
    std::fs::rename(&a, &moved).expect("move the run");
    let shard = moved.join("grasps/part-job-000000.parquet");
    let meta = python_check(
        r#"
import sys, json, pyarrow.parquet as pq
md = pq.read_schema(sys.argv[1]).metadata
print(json.dumps({'meshes': sorted({s['mesh_path'] for s in json.loads(md[b'hugs.scenes'])}),
                  'locked': json.loads(md[b'hugs.locked_joints'])}))
"#,
        &[&shard],
    );
    let meta: serde_json::Value = serde_json::from_str(&meta).expect("metadata json");
    for mesh in meta["meshes"].as_array().expect("meshes") {
        let mesh = mesh.as_str().expect("path");
        assert!(mesh.starts_with("../objects/") && moved.join("grasps").join(mesh).is_file(), "{mesh}");
        let pieces =
            moved.join("objects").join(Path::new(mesh).file_stem().expect("stem")).with_extension("pieces");
        assert!(pieces.is_dir(), "the convex pieces beside {mesh}");
    }
    assert_eq!(meta["locked"]["right"], serde_json::json!(["rh_WRJ2", "rh_WRJ1"]), "{meta}");
    let replayed = tmp.path().join("replayed.parquet");
    let o = Command::new(bin("hugs"))
        .args(["filter", "--in"])
        .arg(&shard)
        .arg("--out")
        .arg(&replayed)
        .output()
        .expect("hugs filter");
    assert!(
        o.status.success(),
        "hugs filter of the moved shard failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let same = python_check(
        "import sys, pyarrow.parquet as pq\n\
         a, b = (pq.read_table(p).column('success').to_pylist() for p in sys.argv[1:])\n\
         print(a == b, len(a))",
        &[&shard, &replayed],
    );
    assert!(same.starts_with("True "), "verdicts of the moved shard: {same}");
    std::fs::rename(&moved, &a).expect("move it back");

    // The Python example reads the run and rebuilds a validated grasp's scene in MuJoCo's bindings.
    let example = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../examples/python/explore_run.py");
    let o = Command::new(hugs_e2e::python())
        .arg(&example)
        .arg(&a)
        .arg("--hugs")
        .arg(bin("hugs"))
        .output()
        .expect("python runs");
    let said = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{}:\n{said}\n{}", example.display(), String::from_utf8_lossy(&o.stderr));
    assert!(
        said.contains("validated") && said.contains("half_diagonal_cm") && said.contains("rebuilding: "),
        "{said}"
    );
    for key in ["grasp", "squeeze"] {
        let line =
            said.lines().find(|l| l.starts_with(&format!("{key}: "))).unwrap_or_else(|| panic!("{said}"));
        let contacts: u32 =
            line[key.len() + 2..].split(' ').next().and_then(|n| n.parse().ok()).expect("count");
        assert!(contacts >= 1, "a validated grasp touches the object at its {key}: {line}");
        let within: f64 = line
            .rsplit("within ")
            .next()
            .and_then(|t| t.split(' ').next())
            .and_then(|v| v.parse().ok())
            .expect("within");
        assert!(within < 1e-5, "the scene holds the row's joints: {line}");
    }

    let Some(chromium) = chromium() else { return };
    let (port, log) = serve(site, BTreeMap::from([("check.html".to_string(), CHECK.to_string())]));
    let profile = tmp.path().join("chromium-profile");
    let started = Instant::now();
    let out = Command::new(&chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--virtual-time-budget=20000",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("http://127.0.0.1:{port}/check.html"))
        .output()
        .expect("chromium runs");
    assert!(out.status.success(), "chromium failed:\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(started.elapsed() < Duration::from_secs(120), "chromium took {:?}", started.elapsed());
    let dom = String::from_utf8_lossy(&out.stdout);
    let json = dom
        .split("<pre id=\"result\">")
        .nth(1)
        .and_then(|s| s.split("</pre>").next())
        .map(unescape)
        .unwrap_or_else(|| panic!("no result in the page:\n{dom}"));
    let page: serde_json::Value =
        serde_json::from_str(&json).unwrap_or_else(|e| panic!("the check page said {json:?}: {e}"));

    // Every request was served; every plot was asked for.
    let log = log.lock().expect("log").clone();
    assert!(log.iter().all(|(_, s)| *s == 200), "requests that failed: {log:?}");
    for p in &plots {
        assert!(
            log.iter().any(|(path, _)| path == &format!("report/plots/{p}")),
            "{p} was not loaded: {log:?}"
        );
    }

    // Every plot is an image with content: axes, text and coloured lines or bars.
    let images = page["images"].as_array().expect("images");
    assert_eq!(images.len(), plots.len(), "{images:?}");
    for img in images {
        let (w, ink, colours) = (img["width"].as_f64(), img["ink"].as_f64(), img["colours"].as_f64());
        assert!(w.is_some_and(|w| w >= 600.0), "{img}");
        assert!(ink.is_some_and(|i| i > 0.01), "a blank plot: {img}");
        assert!(colours.is_some_and(|c| c >= 6.0), "a plot without colours: {img}");
    }

    // The tables' numbers are the summary file's, cell by cell.
    let tables = &page["tables"];
    for (i, dir) in [&a, &b].into_iter().enumerate() {
        let expected = summary(dir);
        let rows = tables[format!("summary-{i}")].as_array().expect("summary table");
        assert_eq!(rows.len(), expected.len(), "one row per (mode, bin) of {}", dir.display());
        let mut total = 0;
        for row in rows {
            let key = (
                row["mode"].as_str().expect("mode").to_string(),
                row["bin_um"].as_str().expect("bin").parse::<i64>().expect("bin"),
            );
            let want = expected.get(&key).unwrap_or_else(|| panic!("{key:?} not in the summary"));
            let cell = |c: &str| row["cells"][c].as_str().expect("cell").to_string();
            let num = |c: &str| cell(c).parse::<f64>().unwrap_or_else(|_| panic!("{c}: {}", cell(c)));
            assert_eq!(
                [num("budget"), num("attempts"), num("converged"), num("validated")],
                want[..4],
                "{key:?}"
            );
            let success = 100.0 * want[3] / want[1];
            assert!(
                (num("success_pct") - success).abs() < 0.051,
                "{key:?}: {} vs {success}",
                cell("success_pct")
            );
            if want[4] < 0.0 {
                assert_eq!(cell("pose_diversity"), "-", "{key:?}");
            } else {
                assert!((num("pose_diversity") - want[4]).abs() < 5e-4, "{key:?}");
            }
            let per_scene = num("budget") / num("scenes");
            assert!((num("budget_per_scene") - per_scene).abs() < 0.0051, "{key:?}");
            total += want[1] as u64;
        }
        // The outcomes add up to the attempts and their validated to the summary's.
        for row in tables[format!("outcomes-{i}")].as_array().expect("outcomes table") {
            let key = (
                row["mode"].as_str().expect("mode").to_string(),
                row["bin_um"].as_str().expect("bin").parse::<i64>().expect("bin"),
            );
            let want = expected[&key];
            let cells = row["cells"].as_object().expect("cells");
            let sum: f64 = cells
                .iter()
                .filter(|(k, _)| *k != "mode" && *k != "bin_cm")
                .map(|(_, v)| v.as_str().expect("count").parse::<f64>().expect("count"))
                .sum();
            assert_eq!(sum, want[1], "{key:?}: outcomes add up to the attempts");
            assert_eq!(cells["validated"].as_str(), Some(format!("{}", want[3]).as_str()), "{key:?}");
        }
        let through = &tables["throughput"][i]["cells"];
        assert_eq!(through["attempts"].as_str(), Some(total.to_string().as_str()), "{through}");
        assert!(
            through["minutes"].as_str().is_some_and(|m| m.parse::<f64>().is_ok_and(|m| m > 0.0)),
            "{through}"
        );
    }
    let fix = tables["converged-1"].as_array().expect("converged table");
    assert!(fix.len() == 1 && fix[0]["mode"] == "single-full", "heur-fix runs Single-Full only: {fix:?}");
}
