//! Where a recording goes: the `--rerun` option every logging binary takes.

use std::path::PathBuf;
use std::str::FromStr;

/// `--rerun spawn | connect[=URL] | save=FILE.rrd | off`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum RerunSink {
    /// No logging (the default for binaries; cheap: nothing is computed for the view).
    #[default]
    Off,
    /// Start a native viewer (`rerun` on `PATH`, e.g. from `pip install rerun-sdk`) and
    /// stream to it.
    Spawn,
    /// Stream to a running viewer over gRPC; `None` = the default local viewer
    /// (`rerun+http://127.0.0.1:9876/proxy`).
    Connect(Option<String>),
    /// Write an `.rrd` file.
    Save(PathBuf),
}

/// A `--rerun` value that is none of the forms.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{0}` is not a Rerun sink: use spawn, connect, connect=URL, save=FILE.rrd or off")]
pub struct SinkParseError(pub String);

impl FromStr for RerunSink {
    type Err = SinkParseError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "off" | "none" => Ok(Self::Off),
            "spawn" => Ok(Self::Spawn),
            "connect" => Ok(Self::Connect(None)),
            _ => {
                if let Some(url) = s.strip_prefix("connect=").filter(|u| !u.is_empty()) {
                    Ok(Self::Connect(Some(url.to_string())))
                } else if let Some(path) = s.strip_prefix("save=").filter(|p| !p.is_empty()) {
                    Ok(Self::Save(PathBuf::from(path)))
                } else {
                    Err(SinkParseError(s.to_string()))
                }
            }
        }
    }
}

impl std::fmt::Display for RerunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Off => write!(f, "off"),
            Self::Spawn => write!(f, "spawn"),
            Self::Connect(None) => write!(f, "connect"),
            Self::Connect(Some(url)) => write!(f, "connect={url}"),
            Self::Save(p) => write!(f, "save={}", p.display()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_parses_and_prints_back() {
        for s in
            ["off", "spawn", "connect", "connect=rerun+http://10.0.0.2:9876/proxy", "save=a/b.rrd"]
        {
            let sink: RerunSink = s.parse().unwrap();
            assert_eq!(sink.to_string(), s);
        }
        assert_eq!("save=x.rrd".parse(), Ok(RerunSink::Save("x.rrd".into())));
        for bad in ["", "save=", "connect=", "record", "spawn=1"] {
            let err = bad.parse::<RerunSink>().unwrap_err();
            assert!(err.to_string().contains("save=FILE.rrd"), "{err}");
        }
    }
}
