//! User waypoint files, CSV or TOML.
//!
//! CSV: a header naming the columns `x,y,depth,speed` (any order, `speed` optional), then one
//! waypoint per line. Blank lines and lines starting with `#` are ignored; an empty `speed`
//! field means "use the course speed".
//!
//! ```text
//! x,y,depth,speed
//! 0,0,20,0.8
//! 40,0,20,0.8
//! 40,30,25,0.5
//! ```
//!
//! TOML: an array of tables named `waypoint`, keys `x`, `y`, `depth` and optional `speed`:
//!
//! ```toml
//! [[waypoint]]
//! x = 40.0
//! y = 0.0
//! depth = 20.0
//! speed = 0.8
//! ```
//!
//! `x` is north and `y` east in metres (offsets from the vehicle's start position), `depth`
//! is metres below the surface, `speed` is m/s for the leg leaving the waypoint.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use super::course::MAX_COURSE_SPEED_MPS;

/// One waypoint as read from a file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// North offset from the start position, metres.
    pub north_m: f64,
    /// East offset from the start position, metres.
    pub east_m: f64,
    /// Depth below the surface, metres (>= 0).
    pub depth_m: f64,
    /// Speed on the leg leaving this waypoint, m/s; `None` means the course default.
    pub speed_mps: Option<f64>,
}

/// Deepest accepted waypoint, metres (RexROV is rated to a few thousand metres; anything
/// beyond this is a typo).
pub const MAX_WAYPOINT_DEPTH_M: f64 = 6000.0;

/// Why a waypoint file was rejected. Lines are 1-based.
#[derive(Debug, thiserror::Error)]
pub enum WaypointError {
    /// The file could not be read.
    #[error("cannot read waypoint file `{path}`: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file name ends neither in `.csv` nor in `.toml`.
    #[error("waypoint file `{0}`: unsupported format, expected a .csv or .toml file")]
    UnsupportedFormat(PathBuf),
    /// The CSV file has no header line.
    #[error("CSV waypoints: missing header line `x,y,depth,speed`")]
    MissingHeader,
    /// The CSV header is wrong (unknown, duplicate or missing column).
    #[error("line {line}: bad header: {message}")]
    Header {
        /// Line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A CSV row has the wrong number of fields.
    #[error("line {line}: expected {expected} fields, found {found}")]
    FieldCount {
        /// Line number.
        line: usize,
        /// Number of header columns.
        expected: usize,
        /// Number of fields on the line.
        found: usize,
    },
    /// A value is not a number or out of range.
    #[error("line {line}, `{key}`: {message}")]
    Value {
        /// Line number.
        line: usize,
        /// Column (CSV) or key (TOML) name.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The TOML file does not parse or has unknown or missing keys (the message names the
    /// line, column and key).
    #[error("TOML waypoints: {0}")]
    Toml(String),
    /// The file holds no waypoint.
    #[error("no waypoints in file")]
    Empty,
    /// An error inside a named file.
    #[error("waypoint file `{path}`: {error}")]
    InFile {
        /// The file.
        path: PathBuf,
        /// The error.
        error: Box<WaypointError>,
    },
}

/// Reads a waypoint file, choosing the format from the extension (`.csv` or `.toml`, any case).
pub fn load_waypoints(path: &Path) -> Result<Vec<Waypoint>, WaypointError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let parse: fn(&str) -> Result<Vec<Waypoint>, WaypointError> = match ext.as_deref() {
        Some("csv") => parse_waypoints_csv,
        Some("toml") => parse_waypoints_toml,
        _ => return Err(WaypointError::UnsupportedFormat(path.to_owned())),
    };
    let text = std::fs::read_to_string(path).map_err(|source| WaypointError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse(&text).map_err(|e| WaypointError::InFile {
        path: path.to_owned(),
        error: Box::new(e),
    })
}

const COLUMNS: [&str; 4] = ["x", "y", "depth", "speed"];

/// Parses CSV waypoints (see the module documentation for the format).
pub fn parse_waypoints_csv(text: &str) -> Result<Vec<Waypoint>, WaypointError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (header_line, header) = lines.next().ok_or(WaypointError::MissingHeader)?;
    // column index of x, y, depth, speed
    let mut index: [Option<usize>; 4] = [None; 4];
    let names: Vec<String> = header
        .split(',')
        .map(|s| s.trim().to_ascii_lowercase())
        .collect();
    for (col, name) in names.iter().enumerate() {
        let Some(k) = COLUMNS.iter().position(|c| c == name) else {
            let message = if name.parse::<f64>().is_ok() {
                "the first line must be the header `x,y,depth,speed`".to_owned()
            } else {
                format!("unknown column `{name}`, expected x, y, depth, speed")
            };
            return Err(WaypointError::Header {
                line: header_line,
                message,
            });
        };
        if index[k].replace(col).is_some() {
            return Err(WaypointError::Header {
                line: header_line,
                message: format!("duplicate column `{name}`"),
            });
        }
    }
    for (k, name) in COLUMNS.iter().enumerate().take(3) {
        if index[k].is_none() {
            return Err(WaypointError::Header {
                line: header_line,
                message: format!("missing column `{name}`"),
            });
        }
    }
    let mut out = Vec::new();
    for (line, row) in lines {
        let fields: Vec<&str> = row.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(WaypointError::FieldCount {
                line,
                expected: names.len(),
                found: fields.len(),
            });
        }
        let number = |k: usize| -> Result<Option<f64>, WaypointError> {
            let Some(col) = index[k] else { return Ok(None) };
            let f = fields[col];
            if f.is_empty() {
                return Ok(None);
            }
            f.parse::<f64>()
                .map(Some)
                .map_err(|_| WaypointError::Value {
                    line,
                    key: COLUMNS[k].to_owned(),
                    message: format!("`{f}` is not a number"),
                })
        };
        let required = |k: usize| -> Result<f64, WaypointError> {
            number(k)?.ok_or_else(|| WaypointError::Value {
                line,
                key: COLUMNS[k].to_owned(),
                message: "missing value".to_owned(),
            })
        };
        let wp = Waypoint {
            north_m: required(0)?,
            east_m: required(1)?,
            depth_m: required(2)?,
            speed_mps: number(3)?,
        };
        validate(&wp, |_| line)?;
        out.push(wp);
    }
    if out.is_empty() {
        return Err(WaypointError::Empty);
    }
    Ok(out)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlFile {
    waypoint: Vec<TomlWaypoint>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TomlWaypoint {
    x: Spanned<f64>,
    y: Spanned<f64>,
    depth: Spanned<f64>,
    speed: Option<Spanned<f64>>,
}

/// Parses TOML waypoints (see the module documentation for the format).
pub fn parse_waypoints_toml(text: &str) -> Result<Vec<Waypoint>, WaypointError> {
    let file: TomlFile =
        toml::from_str(text).map_err(|e| WaypointError::Toml(e.to_string().trim().to_owned()))?;
    if file.waypoint.is_empty() {
        return Err(WaypointError::Empty);
    }
    let line_of = |offset: usize| text[..offset.min(text.len())].matches('\n').count() + 1;
    let mut out = Vec::with_capacity(file.waypoint.len());
    for w in &file.waypoint {
        let wp = Waypoint {
            north_m: *w.x.get_ref(),
            east_m: *w.y.get_ref(),
            depth_m: *w.depth.get_ref(),
            speed_mps: w.speed.as_ref().map(|s| *s.get_ref()),
        };
        let spans = [
            w.x.span().start,
            w.y.span().start,
            w.depth.span().start,
            w.speed.as_ref().map_or(0, |s| s.span().start),
        ];
        validate(&wp, |k| line_of(spans[k]))?;
        out.push(wp);
    }
    Ok(out)
}

/// Range checks; `line(k)` gives the line of column/key `k` of [`COLUMNS`].
fn validate(wp: &Waypoint, line: impl Fn(usize) -> usize) -> Result<(), WaypointError> {
    let err = |k: usize, message: String| WaypointError::Value {
        line: line(k),
        key: COLUMNS[k].to_owned(),
        message,
    };
    for (k, v) in [wp.north_m, wp.east_m, wp.depth_m].into_iter().enumerate() {
        if !v.is_finite() {
            return Err(err(k, format!("{v} is not a finite number")));
        }
    }
    if !(0.0..=MAX_WAYPOINT_DEPTH_M).contains(&wp.depth_m) {
        return Err(err(
            2,
            format!(
                "depth {} m is out of range (0 to {MAX_WAYPOINT_DEPTH_M} m below the surface)",
                wp.depth_m
            ),
        ));
    }
    if let Some(v) = wp.speed_mps
        && !(v.is_finite() && v > 0.0 && v <= MAX_COURSE_SPEED_MPS)
    {
        return Err(err(
            3,
            format!("speed {v} m/s is out of range (must be > 0 and <= {MAX_COURSE_SPEED_MPS})"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn good_csv_parses() {
        let text =
            "\u{feff}# survey box\nx, y, depth, speed\n0,0,20,0.8\n\n40,0,20,\n40,30.5,25.25,0.5\n";
        let w = parse_waypoints_csv(text).unwrap();
        assert_eq!(w.len(), 3);
        assert_eq!(
            w[2],
            Waypoint {
                north_m: 40.0,
                east_m: 30.5,
                depth_m: 25.25,
                speed_mps: Some(0.5)
            }
        );
        assert_eq!(w[1].speed_mps, None);
        // Columns in another order, no speed column.
        let w = parse_waypoints_csv("depth,y,x\n30,2,1\n").unwrap();
        assert_eq!(
            w,
            vec![Waypoint {
                north_m: 1.0,
                east_m: 2.0,
                depth_m: 30.0,
                speed_mps: None
            }]
        );
    }

    fn csv_err(text: &str) -> String {
        parse_waypoints_csv(text).unwrap_err().to_string()
    }

    #[test]
    fn bad_csv_names_line_and_column() {
        assert_eq!(
            csv_err("x,y,depth,speed\n0,0,20,0.8\n10,0,abc,0.8\n"),
            "line 3, `depth`: `abc` is not a number"
        );
        assert_eq!(
            csv_err("x,y,depth,speed\n0,0,20\n"),
            "line 2: expected 4 fields, found 3"
        );
        assert_eq!(
            csv_err("x,y,dept,speed\n0,0,20,1\n"),
            "line 1: bad header: unknown column `dept`, expected x, y, depth, speed"
        );
        assert_eq!(
            csv_err("0,0,20,1\n"),
            "line 1: bad header: the first line must be the header `x,y,depth,speed`"
        );
        assert_eq!(
            csv_err("x,y,speed\n0,0,1\n"),
            "line 1: bad header: missing column `depth`"
        );
        assert_eq!(
            csv_err("x,x,y,depth\n"),
            "line 1: bad header: duplicate column `x`"
        );
        assert_eq!(
            csv_err("# c\nx,y,depth,speed\n0,0,20,1\n5,0,-3,1\n"),
            "line 4, `depth`: depth -3 m is out of range (0 to 6000 m below the surface)"
        );
        assert_eq!(
            csv_err("x,y,depth,speed\n0,0,20,0\n"),
            "line 2, `speed`: speed 0 m/s is out of range (must be > 0 and <= 2)"
        );
        assert_eq!(
            csv_err("x,y,depth,speed\nNaN,0,20,1\n"),
            "line 2, `x`: NaN is not a finite number"
        );
        assert_eq!(
            csv_err("x,y,depth,speed\n,0,20,1\n"),
            "line 2, `x`: missing value"
        );
        assert_eq!(csv_err("x,y,depth,speed\n"), "no waypoints in file");
        assert_eq!(
            csv_err("\n# nothing\n"),
            "CSV waypoints: missing header line `x,y,depth,speed`"
        );
    }

    #[test]
    fn good_toml_parses_with_integers_and_optional_speed() {
        let text = "[[waypoint]]\nx = 0\ny = 0\ndepth = 20\nspeed = 0.8\n\n[[waypoint]]\nx = 40.5\ny = -3.0\ndepth = 22.0\n";
        let w = parse_waypoints_toml(text).unwrap();
        assert_eq!(w.len(), 2);
        assert_eq!(w[0].speed_mps, Some(0.8));
        assert_eq!(
            w[1],
            Waypoint {
                north_m: 40.5,
                east_m: -3.0,
                depth_m: 22.0,
                speed_mps: None
            }
        );
    }

    #[test]
    fn bad_toml_names_line_and_key() {
        let unknown = "[[waypoint]]\nx = 0\ny = 0\ndepth = 20\nsped = 0.8\n";
        let e = parse_waypoints_toml(unknown).unwrap_err().to_string();
        assert!(e.contains("sped") && e.contains("line 5"), "{e}");
        let missing = "[[waypoint]]\nx = 0\ndepth = 20\n";
        let e = parse_waypoints_toml(missing).unwrap_err().to_string();
        assert!(e.contains("missing field `y`"), "{e}");
        let not_number = "[[waypoint]]\nx = 0\ny = \"east\"\ndepth = 20\n";
        let e = parse_waypoints_toml(not_number).unwrap_err().to_string();
        assert!(e.contains("line 3"), "{e}");
        let range = "[[waypoint]]\nx = 0\ny = 0\ndepth = 20\n\n[[waypoint]]\nx = 1\ny = 0\ndepth = 20\nspeed = -1\n";
        let e = parse_waypoints_toml(range).unwrap_err().to_string();
        assert_eq!(
            e,
            "line 10, `speed`: speed -1 m/s is out of range (must be > 0 and <= 2)"
        );
        let e = parse_waypoints_toml("title = 'x'\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("title"), "{e}");
        let e = parse_waypoints_toml("waypoint = []\n")
            .unwrap_err()
            .to_string();
        assert_eq!(e, "no waypoints in file");
    }

    #[test]
    fn files_load_by_extension_with_path_in_errors() {
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
        let csv = load_waypoints(&data.join("box.csv")).unwrap();
        let toml = load_waypoints(&data.join("box.toml")).unwrap();
        assert_eq!(csv, toml);
        assert_eq!(csv.len(), 5);
        let e = load_waypoints(&data.join("bad_speed.csv"))
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("waypoint file `") && e.contains("bad_speed.csv`: line 4, `speed`"),
            "{e}"
        );
        let e = load_waypoints(Path::new("missing.toml")).unwrap_err();
        assert!(matches!(e, WaypointError::Io { .. }), "{e}");
        let e = load_waypoints(Path::new("route.gpx")).unwrap_err();
        assert!(matches!(e, WaypointError::UnsupportedFormat(_)), "{e}");
    }
}
