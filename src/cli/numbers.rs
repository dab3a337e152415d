//! clap value parsers for numeric flags: every number is checked against its range when it is
//! parsed, and the error (exit status 2) names the flag, so `--radius inf` cannot hang a stage
//! and `--runs 0` cannot make an empty table. Each flag's `--help` ends with its range
//! ("Range: 1..=22.", "Range: > 0.", "Range: any u64."); a test in `cli` checks that every
//! numeric flag says one.

use lidar_mcap::model::MAX_SURFACE_CELL;

/// A whole number of type `T` in `min..=max` (`max = u64::MAX`: no upper bound), else
/// "`v` must be at least `min`" or "`v` is not in `min..=max`", as clap's own ranges say it.
pub fn whole<T: TryFrom<u64> + Clone + Send + Sync + 'static>(
    min: u64,
    max: u64,
) -> impl Fn(&str) -> Result<T, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        let v: u64 = s
            .trim()
            .parse()
            .map_err(|_| format!("{s:?} is not a whole number"))?;
        if v < min {
            return Err(if max == u64::MAX {
                format!("{v} must be at least {min}")
            } else {
                format!("{v} is not in {min}..={max}")
            });
        }
        if v > max {
            return Err(format!("{v} is not in {min}..={max}"));
        }
        T::try_from(v).map_err(|_| format!("{v} is too large"))
    }
}

fn parse<T: std::str::FromStr + Copy + Into<f64>>(s: &str) -> Result<T, String> {
    let v: T = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if !v.into().is_finite() {
        return Err(format!("{s:?} is not finite"));
    }
    Ok(v)
}

/// Any finite number.
pub fn finite(s: &str) -> Result<f32, String> {
    parse(s)
}

/// A finite number for which `ok` holds, else "`s` must be `what`".
fn checked<T: std::str::FromStr + Copy + Into<f64>>(
    s: &str,
    ok: impl Fn(T) -> bool,
    what: &str,
) -> Result<T, String> {
    let v: T = parse(s)?;
    if ok(v) {
        Ok(v)
    } else {
        Err(format!("{s} must be {what}"))
    }
}

/// A finite number above 0.
pub fn positive(s: &str) -> Result<f32, String> {
    checked(s, |v: f32| v > 0.0, "above 0")
}

/// A finite number of at least 0.
pub fn non_negative(s: &str) -> Result<f32, String> {
    checked(s, |v: f32| v >= 0.0, "at least 0")
}

/// A fraction in (0, 1].
pub fn fraction(s: &str) -> Result<f32, String> {
    checked(s, |v: f32| v > 0.0 && v <= 1.0, "above 0 and at most 1")
}

/// A probability strictly between 0 and 1 (`--occupancy-threshold`).
pub fn open_unit(s: &str) -> Result<f32, String> {
    checked(s, |v: f32| v > 0.0 && v < 1.0, "above 0 and below 1")
}

/// A probability in [0, 1) (`--occupancy-prune-threshold`: 0 turns it off).
pub fn unit_below_one(s: &str) -> Result<f32, String> {
    checked(
        s,
        |v: f32| (0.0..1.0).contains(&v),
        "at least 0 and below 1",
    )
}

/// A share in [0, 1].
pub fn share(s: &str) -> Result<f32, String> {
    checked(s, |v: f32| (0.0..=1.0).contains(&v), "between 0 and 1")
}

/// A finite `f64` above 0 (learning rates).
pub fn positive_f64(s: &str) -> Result<f64, String> {
    checked(s, |v: f64| v > 0.0, "above 0")
}

/// `eval --unseen-distance`: in (0, 50] metres (beyond the 50 m crop nothing is unseen).
pub fn unseen_distance(s: &str) -> Result<f64, String> {
    checked(s, |v: f64| v > 0.0 && v <= 50.0, "above 0 and at most 50")
}

/// `complete --fill-distance`: in (0, 50] metres.
pub fn fill_distance(s: &str) -> Result<f32, String> {
    checked(s, |v: f32| v > 0.0 && v <= 50.0, "above 0 and at most 50")
}

/// `complete --surface-cell`: metres in (0, [`MAX_SURFACE_CELL`]].
pub fn surface_cell(s: &str) -> Result<f32, String> {
    checked(
        s,
        |v: f32| v > 0.0 && v <= MAX_SURFACE_CELL,
        &format!("greater than 0 and at most {MAX_SURFACE_CELL}"),
    )
}

/// `complete --agreement-voxel`: metres in [`AGREEMENT_VOXEL_RANGE`].
pub fn agreement_voxel(s: &str) -> Result<f32, String> {
    let range = lidar_mcap::model::AGREEMENT_VOXEL_RANGE;
    checked(
        s,
        |v: f32| range.contains(&v),
        &format!("at least {} and at most {}", range.start(), range.end()),
    )
}

/// `complete --free-space-margin`: metres in [0, 50].
pub fn free_space_margin(s: &str) -> Result<f32, String> {
    checked(
        s,
        |v: f32| (0.0..=50.0).contains(&v),
        "at least 0 and at most 50",
    )
}

/// A finite number in (0, `max`].
pub fn positive_up_to(
    max: f32,
) -> impl Fn(&str) -> Result<f32, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        checked(
            s,
            |v: f32| v > 0.0 && v <= max,
            &format!("above 0 and at most {max}"),
        )
    }
}

/// A finite number in [0, `max`].
pub fn non_negative_up_to(
    max: f32,
) -> impl Fn(&str) -> Result<f32, String> + Clone + Send + Sync + 'static {
    move |s: &str| {
        checked(
            s,
            |v: f32| (0.0..=max).contains(&v),
            &format!("between 0 and {max}"),
        )
    }
}

/// A length in metres above 0 and at least `min`, else "`s` m is below the `min` m minimum".
fn at_least(s: &str, min: f32) -> Result<f32, String> {
    let v = positive(s)?;
    if v >= min {
        Ok(v)
    } else {
        Err(format!("{s} m is below the {min} m minimum"))
    }
}

/// A lattice spacing in metres: at least 1 cm, so that a typo cannot ask for billions of
/// points.
pub fn spacing(s: &str) -> Result<f32, String> {
    at_least(s, 0.01)
}

/// A voxel or cell edge in metres: at least 1 mm, so that `floor(p / edge)` of any coordinate
/// (scans are refused beyond 100 km) fits the `i32` keys of voxels and cells, far from
/// saturating.
pub fn voxel(s: &str) -> Result<f32, String> {
    at_least(s, 0.001)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refuse_non_finite_and_out_of_range_values() {
        for bad in ["inf", "-inf", "NaN", "x", ""] {
            assert!(finite(bad).is_err(), "{bad}");
        }
        assert_eq!(finite("-4").unwrap(), -4.0);
        assert!(positive("0").is_err() && positive("1e-3").is_ok());
        assert!(non_negative("-0.1").is_err() && non_negative("0").is_ok());
        assert!(fraction("0").is_err() && fraction("1").is_ok() && fraction("1.5").is_err());
        assert!(positive_f64("1e400").is_err());
        assert!(spacing("0.001").is_err() && spacing("0.05").is_ok());
        assert!(voxel("0.0001").is_err() && voxel("0.001").is_ok());
        let radius = positive_up_to(1000.0);
        assert!(radius("0").is_err() && radius("1000").is_ok() && radius("1001").is_err());
        let cfg = non_negative_up_to(20.0);
        assert!(cfg("0").is_ok() && cfg("20").is_ok() && cfg("20.5").is_err());
    }

    #[test]
    fn whole_numbers_in_their_range() {
        let runs = whole::<usize>(1, 1000);
        assert_eq!(runs("5"), Ok(5));
        assert_eq!(runs("0").unwrap_err(), "0 is not in 1..=1000");
        assert_eq!(runs("1001").unwrap_err(), "1001 is not in 1..=1000");
        assert!(runs("-1").is_err() && runs("1.5").is_err() && runs("").is_err());
        let limit = whole::<usize>(1, u64::MAX);
        assert_eq!(limit("0").unwrap_err(), "0 must be at least 1");
        assert_eq!(limit(&u64::MAX.to_string()), Ok(usize::MAX));
    }
}
