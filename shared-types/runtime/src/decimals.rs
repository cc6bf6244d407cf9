//! Fixed decimals for the figures of the CSV files the project writes: a serde
//! `serialize_with` helper, so a row struct writes a float as `{:.N}` does
//! (`#[serde(serialize_with = "decimals::<3, _>")]`). Off the per-step path: it formats
//! through a `String`; the motor log, written per step, has its own stack formatter.

/// `x` with `N` decimals.
pub fn decimals<const N: usize, S: serde::Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&format_args!("{x:.*}", N))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Serialize)]
    struct Row {
        #[serde(serialize_with = "decimals::<2, _>")]
        a: f64,
        #[serde(serialize_with = "decimals::<0, _>")]
        b: f64,
    }

    #[test]
    fn figures_are_written_as_the_float_formatter_writes_them() {
        let mut out = csv::Writer::from_writer(Vec::new());
        for (a, b) in [(1.005, 2.5), (-0.0, f64::NAN), (12345.678, 1e3)] {
            out.serialize(Row { a, b }).unwrap();
            assert!(format!("{a:.2}") != "" && format!("{b:.0}") != "");
        }
        let text = String::from_utf8(out.into_inner().unwrap()).unwrap();
        let want = format!(
            "a,b\n{:.2},{:.0}\n{:.2},{:.0}\n{:.2},{:.0}\n",
            1.005,
            2.5,
            -0.0,
            f64::NAN,
            12345.678,
            1e3
        );
        assert_eq!(text, want);
    }
}
