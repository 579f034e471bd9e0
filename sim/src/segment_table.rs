//! The one per-segment results table (`hippo-sim expert` prints it for one episode, the actor's
//! `--eval` for several).

use crate::colon::Segment;
use crate::metrics::{EpisodeMetrics, SegmentMetrics};

/// Rows: the six segments, then the whole episode. For each, over the episodes that visited it:
/// the count, mean steps, mean ATE (mean of the per-episode standard deviations) in mm, mean S,
/// mean Jerk in mm/s³, mean collisions and violations, and the largest contact force in N. A
/// segment no episode visited shows a count of 0.
pub fn segment_table(episodes: &[&EpisodeMetrics]) -> String {
    let mut s = format!(
        "{:<11} {:>8} {:>7} {:>16} {:>7} {:>12} {:>10} {:>10} {:>7}\n",
        "segment",
        "episodes",
        "steps",
        "ATE mm (std)",
        "S",
        "Jerk mm/s^3",
        "collisions",
        "violations",
        "maxF N"
    );
    let rows = Segment::ALL
        .iter()
        .map(|seg| (seg.name().to_string(), Some(seg.index())));
    for (name, idx) in rows.chain(std::iter::once(("total".to_string(), None))) {
        let ms: Vec<&SegmentMetrics> = episodes
            .iter()
            .map(|e| match idx {
                Some(k) => &e.per_segment[k],
                None => &e.total,
            })
            .filter(|m| m.steps > 0)
            .collect();
        if ms.is_empty() {
            s.push_str(&format!("{name:<11} {:>8}\n", 0));
            continue;
        }
        let n = ms.len() as f64;
        let mean = |f: &dyn Fn(&SegmentMetrics) -> f64| ms.iter().map(|m| f(m)).sum::<f64>() / n;
        let max_force = ms.iter().map(|m| m.max_force_n).fold(0.0, f64::max);
        s.push_str(&format!(
            "{name:<11} {:>8} {:>7.0} {:>8.2} ({:>5.2}) {:>7.3} {:>12.2} {:>10.1} {:>10.1} {:>7.3}\n",
            ms.len(),
            mean(&|m| m.steps as f64),
            mean(&|m| m.ate_m * 1e3),
            mean(&|m| m.ate_std_m * 1e3),
            mean(&|m| m.security),
            mean(&|m| m.jerk_m_per_s3 * 1e3),
            mean(&|m| m.collisions as f64),
            mean(&|m| m.violations as f64),
            max_force,
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(steps: u32, ate_mm: f64, s: f64, collisions: u32, max_f: f64) -> SegmentMetrics {
        SegmentMetrics {
            steps,
            ate_m: ate_mm * 1e-3,
            security: s,
            collisions,
            max_force_n: max_f,
            ..Default::default()
        }
    }

    #[test]
    fn rows_average_over_the_episodes_that_visited_each_segment() {
        let mut a = EpisodeMetrics::default();
        a.per_segment[0] = seg(10, 2.0, 0.9, 1, 0.5);
        a.total = seg(10, 2.0, 0.9, 1, 0.5);
        let mut b = EpisodeMetrics::default();
        b.per_segment[0] = seg(30, 4.0, 0.7, 3, 1.5);
        b.per_segment[1] = seg(5, 1.0, 1.0, 0, 0.0);
        b.total = seg(35, 3.0, 0.8, 3, 1.5);
        let t = segment_table(&[&a, &b]);
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 1 + 6 + 1, "{t}");
        // Rectum: both episodes, (10 + 30) / 2 steps, (2 + 4) / 2 mm, (0.9 + 0.7) / 2, 2
        // collisions on average, the larger force.
        let rectum: Vec<&str> = lines[1].split_whitespace().collect();
        assert_eq!(
            rectum,
            [
                "rectum", "2", "20", "3.00", "(", "0.00)", "0.800", "0.00", "2.0", "0.0", "1.500"
            ],
            "{t}"
        );
        // Sigmoid: only b.
        assert!(
            lines[2].starts_with("sigmoid") && lines[2].contains(" 1 "),
            "{t}"
        );
        // Unvisited segments show 0 episodes.
        assert_eq!(
            lines[3].split_whitespace().collect::<Vec<_>>()[1],
            "0",
            "{t}"
        );
        assert!(lines[7].starts_with("total"), "{t}");
    }
}
