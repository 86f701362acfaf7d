//! Argument types shared by the operator's commands and the research bench.

/// A comma-separated vector of finite numbers, e.g. `1.4,5.1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Vector(pub Vec<f64>);

impl std::str::FromStr for Vector {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let mut v = Vec::new();
        for (i, part) in s.split(',').enumerate() {
            let part = part.trim();
            let x: f64 = part.parse().map_err(|_| format!("component {i} `{part}` is not a number"))?;
            if !x.is_finite() {
                return Err(format!("component {i} `{part}` is not finite"));
            }
            v.push(x);
        }
        Ok(Vector(v))
    }
}
