//! The REST API's JSON: the odometry reading the robot answers with (parsed and checked)
//! and the body velocity it is sent.

/// Names of the seven numbers of an odometry reading, in order.
pub const ODOMETRY_FIELDS: [&str; 7] = ["x", "y", "rot", "vx", "vy", "omega", "seq"];

/// One odometry reading as the API reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryReading {
    /// `[x, y, rot]` in the robot's odometry frame (m, m, rad).
    pub pose: [f64; 3],
    /// `[vx, vy, omega]` in the robot's own frame (m/s, m/s, rad/s).
    pub velocity: [f64; 3],
    /// The reading's sequence number.
    pub seq: u64,
}

/// Parses an odometry body `[x, y, rot, vx, vy, omega, seq]`. Accepts `NaN` / `Infinity`
/// spellings only to reject them with a clear message. The error says what is wrong (it does
/// not name the URL; [`RobotinoRest`](super::RobotinoRest) adds that).
pub fn parse_odometry(body: &str) -> Result<OdometryReading, String> {
    let text = body.trim();
    let numbers: Vec<f64> = match serde_json::from_str::<Vec<serde_json::Value>>(text) {
        Ok(values) => {
            let mut numbers = Vec::with_capacity(values.len());
            for (i, v) in values.iter().enumerate() {
                match v.as_f64() {
                    Some(x) => numbers.push(x),
                    None => {
                        let name = ODOMETRY_FIELDS.get(i).copied().unwrap_or("extra");
                        return Err(format!("entry {i} ({name}) is not a number: {v}"));
                    }
                }
            }
            numbers
        }
        // Servers that print non-finite floats write `NaN` or `Infinity`, which is not JSON:
        // recognise that case to say so, rather than "malformed JSON".
        Err(e) => match lenient_numbers(text) {
            Some(n) if n.iter().any(|x| !x.is_finite()) => n,
            _ => {
                return Err(format!(
                    "malformed JSON ({e}) in body `{}`",
                    excerpt(text, 80)
                ))
            }
        },
    };
    if numbers.len() != 7 {
        return Err(format!(
            "expected 7 numbers [x,y,rot,vx,vy,omega,seq], got {}",
            numbers.len()
        ));
    }
    if let Some(i) = numbers.iter().position(|x| !x.is_finite()) {
        return Err(format!(
            "entry {i} ({}) is not finite: {}",
            ODOMETRY_FIELDS[i], numbers[i]
        ));
    }
    let s = numbers[6];
    if s < 0.0 || s.fract() != 0.0 || s > 9_007_199_254_740_992.0 {
        return Err(format!(
            "entry 6 (seq) must be a non-negative integer, got {s}"
        ));
    }
    Ok(OdometryReading {
        pose: [numbers[0], numbers[1], numbers[2]],
        velocity: [numbers[3], numbers[4], numbers[5]],
        seq: s as u64,
    })
}

/// The JSON body of `POST /data/omnidrive`: the body velocity `[vx, vy, ω]`.
pub(super) fn command_body(command: [f64; 3]) -> Result<String, serde_json::Error> {
    serde_json::to_string(&command)
}

/// `[a, b, …]` split at commas and parsed as Rust floats (which accept `NaN`, `inf`,
/// `Infinity`), or `None`.
fn lenient_numbers(text: &str) -> Option<Vec<f64>> {
    let inner = text.strip_prefix('[')?.strip_suffix(']')?;
    inner
        .split(',')
        .map(|t| t.trim().parse::<f64>().ok())
        .collect()
}

/// `text`, cut after `max_chars` characters (with `…`), for error messages.
pub(super) fn excerpt(text: &str, max_chars: usize) -> String {
    if text.chars().count() <= max_chars {
        text.to_string()
    } else {
        let head: String = text.chars().take(max_chars).collect();
        format!("{head}…")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_odometry_and_names_what_is_wrong() {
        let r = parse_odometry(" [1.5, -2, 0.25, 0.1, 0, -0.5, 42]\n").unwrap();
        assert_eq!(r.pose, [1.5, -2.0, 0.25]);
        assert_eq!(r.velocity, [0.1, 0.0, -0.5]);
        assert_eq!(r.seq, 42);
        let e = parse_odometry("[1, 2, 3, 4, 5]").unwrap_err();
        assert_eq!(e, "expected 7 numbers [x,y,rot,vx,vy,omega,seq], got 5");
        assert!(parse_odometry("{\"x\": 1}")
            .unwrap_err()
            .starts_with("malformed JSON"));
        assert!(parse_odometry("")
            .unwrap_err()
            .starts_with("malformed JSON"));
        assert_eq!(
            parse_odometry("[0, 0, 0, 0, -inf, 0, 1]").unwrap_err(),
            "entry 4 (vy) is not finite: -inf"
        );
        assert_eq!(
            parse_odometry("[0, 0, 0, 0, 0, 0, -1]").unwrap_err(),
            "entry 6 (seq) must be a non-negative integer, got -1"
        );
        assert_eq!(
            parse_odometry("[0, 0, \"a\", 0, 0, 0, 1]").unwrap_err(),
            "entry 2 (rot) is not a number: \"a\""
        );
        // Long bodies are cut in the message.
        let long = format!("[{}", "1,".repeat(200));
        assert!(parse_odometry(&long).unwrap_err().ends_with("…`"));
    }
}
