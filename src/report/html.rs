//! `index.html`: one page that shows a report's figures (the PNGs, each linked to its SVG)
//! with what produced the folder and a table of its episodes or seeds.

use super::data::{ExperimentData, Folder, RunData};
use crate::learn::EpisodeRecord;
use crate::run_dir::RunRecord;
use std::fmt::Write;

/// One figure on the page.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureEntry {
    /// The files' stem in the report folder (`learning`: `learning.png`, `learning.svg`).
    pub stem: String,
    /// The heading.
    pub title: String,
    /// What the figure shows and how to read it.
    pub caption: String,
}

/// Text escaped for HTML content and attribute values. Five replacements, so no crate.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:1450px;color:#222}\
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;\
text-align:right}th{background:#f3f3f3}td.l,th.l{text-align:left}figure{margin:2em 0}\
img{max-width:100%;border:1px solid #ddd}figcaption{max-width:1100px;margin-top:.5em}\
code{background:#f3f3f3;padding:0 3px}";

fn page(title: &str, body: &str) -> String {
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n\
         <style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n{body}</body>\n</html>\n",
        escape(title),
        escape(title)
    )
}

/// The record's provenance as a two-column table.
fn provenance(out: &mut String, record: &RunRecord, extra: &[(&str, String)]) {
    let rows = [
        ("program", format!("{} {}", record.program, record.version)),
        ("started (UTC)", record.started.clone()),
        ("command line", record.command_line.join(" ")),
        ("config file", record.config_file.clone()),
        ("overrides", record.overrides.join(" ")),
    ];
    out.push_str("<table>\n");
    for (k, v) in rows.iter().chain(extra) {
        let _ = writeln!(
            out,
            "<tr><th class=\"l\">{}</th><td class=\"l\"><code>{}</code></td></tr>",
            escape(k),
            escape(v)
        );
    }
    out.push_str("</table>\n");
}

fn figures(out: &mut String, entries: &[FigureEntry]) {
    for f in entries {
        let stem = escape(&f.stem);
        let _ = writeln!(
            out,
            "<figure id=\"{stem}\">\n<h2>{}</h2>\n<a href=\"{stem}.svg\"><img src=\"{stem}.png\" alt=\"{}\"></a>\n\
             <figcaption>{} <a href=\"{stem}.svg\">SVG</a>, <a href=\"{stem}.png\">PNG</a>.</figcaption>\n</figure>",
            escape(&f.title),
            escape(&f.title),
            escape(&f.caption)
        );
    }
}

fn episode_table(out: &mut String, rows: &[EpisodeRecord]) {
    out.push_str(
        "<table>\n<tr><th>episode</th><th>transitions</th><th>support points</th><th>VI sweeps</th>\
         <th>learner s</th><th>return</th><th>final error (cm)</th><th>success</th>\
         <th>safe fallbacks</th><th>deadline misses</th><th>cut</th></tr>\n",
    );
    for r in rows {
        let _ = writeln!(
            out,
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{:.2}</td><td>{:.3}</td><td>{}</td>\
             <td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            r.episode,
            r.transitions,
            r.support_points,
            r.vi_sweeps,
            r.learner_seconds,
            r.episode_return,
            r.final_error_m
                .map_or("–".to_string(), |e| format!("{:.2}", e * 100.0)),
            r.success,
            r.safe_fallbacks,
            r.deadline_misses,
            if r.cut { "cut" } else { "" }
        );
    }
    out.push_str("</table>\n");
}

/// The page of a run folder's report.
pub fn run_page(run: &RunData, entries: &[FigureEntry]) -> String {
    let mut body = String::new();
    provenance(
        &mut body,
        &run.record,
        &[("seed", run.record.seed.to_string())],
    );
    body.push_str("<h2>Episodes</h2>\n");
    episode_table(&mut body, &run.episodes);
    figures(&mut body, entries);
    page(&format!("pvi report: {}", folder_name(&run.dir)), &body)
}

/// The page of an experiment folder's report; each seed's own report is linked.
pub fn experiment_page(exp: &ExperimentData, entries: &[FigureEntry]) -> String {
    let s = &exp.summary;
    let parallel = if s.seeds_in_parallel > 1 {
        format!(
            "{} at a time: they shared the cores, so each seed's learner seconds include waiting \
             for the others (time them with --jobs 1)",
            s.seeds_in_parallel
        )
    } else {
        "one at a time: learner seconds are each seed's own".to_string()
    };
    let mut body = String::new();
    provenance(
        &mut body,
        &exp.record,
        &[
            ("variant", exp.variant()),
            ("seeds", format!("{:?}", s.seeds)),
            ("seeds ran", parallel),
        ],
    );
    let _ = writeln!(
        body,
        "<p>Success rate {:.2}; successes by episode {:?}.</p>",
        s.success_rate, s.successes_by_episode
    );
    body.push_str(
        "<table>\n<tr><th>seed</th><th>first success (episode)</th><th>final error (cm)</th>\
         <th>slowest learner step (s)</th><th class=\"l\">report</th></tr>\n",
    );
    for (i, seed) in s.seeds.iter().enumerate() {
        let dir = exp
            .seeds
            .get(i)
            .map(|r| folder_name(&r.dir))
            .unwrap_or_default();
        let slowest = s
            .learner_seconds
            .get(i)
            .map_or(0.0, |v| v.iter().copied().fold(0.0, f64::max));
        let _ = writeln!(
            body,
            "<tr><td>{seed}</td><td>{}</td><td>{}</td><td>{slowest:.2}</td>\
             <td class=\"l\"><a href=\"../{d}/report/index.html\">{d}</a></td></tr>",
            s.episodes_to_success
                .get(i)
                .copied()
                .flatten()
                .map_or("–".to_string(), |e| e.to_string()),
            s.final_error_m
                .get(i)
                .copied()
                .flatten()
                .map_or("–".to_string(), |e| format!("{:.2}", e * 100.0)),
            d = escape(&dir)
        );
    }
    body.push_str("</table>\n");
    figures(&mut body, entries);
    page(&format!("pvi report: {}", folder_name(&exp.dir)), &body)
}

/// The page of a comparison of folders (`labels[i]` names `folders[i]`): per folder its label,
/// seeds, successes by episode and median final error, and a link to its own report.
pub fn comparison_page(folders: &[Folder], labels: &[String], entries: &[FigureEntry]) -> String {
    let mut body = String::from(
        "<table>\n<tr><th class=\"l\">line</th><th>seeds</th><th>successes by episode</th>\
         <th>median final error (cm)</th><th class=\"l\">report</th></tr>\n",
    );
    for (folder, label) in folders.iter().zip(labels) {
        let (dir, seeds, successes, median) = match folder {
            Folder::Run(run) => {
                let successes: Vec<usize> = run
                    .episodes
                    .iter()
                    .map(|e| usize::from(e.success))
                    .collect();
                let last = run.episodes.last().and_then(|e| e.final_error_m);
                (&run.dir, 1, successes, last)
            }
            Folder::Experiment(exp) => (
                &exp.dir,
                exp.summary.seeds.len(),
                exp.summary.successes_by_episode.clone(),
                exp.summary.median_final_error_m,
            ),
        };
        let link = std::fs::canonicalize(dir)
            .unwrap_or_else(|_| dir.clone())
            .join("report")
            .join("index.html");
        let _ = writeln!(
            body,
            "<tr><td class=\"l\">{}</td><td>{seeds}</td><td>{successes:?}</td><td>{}</td>\
             <td class=\"l\"><a href=\"file://{}\">{}</a></td></tr>",
            escape(label),
            median.map_or("–".to_string(), |e| format!("{:.2}", e * 100.0)),
            escape(&link.display().to_string()),
            escape(&folder_name(dir))
        );
    }
    body.push_str("</table>\n");
    figures(&mut body, entries);
    page("pvi report: comparison", &body)
}

/// The last component of `dir` (the whole path when it has none).
pub(super) fn folder_name(dir: &std::path::Path) -> String {
    dir.file_name().map_or_else(
        || dir.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    )
}

#[cfg(test)]
mod tests {
    use super::escape;

    #[test]
    fn markup_is_escaped() {
        assert_eq!(
            escape(r#"<a href="x">&'</a>"#),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;&lt;/a&gt;"
        );
    }
}
