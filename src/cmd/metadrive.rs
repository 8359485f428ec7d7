//! `--vehicle native|metadrive` of `hdsac online` and `hdsac eval`. The MetaDrive bridge itself
//! (started as a session's worker, a policy evaluated on it) is [`hdsac_online::metadrive`].

use hdsac_online::run_dir;

/// Which vehicle a session or an evaluation drives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum VehicleKind {
    /// The native simulator (embedded, or `hdsac sim serve` workers).
    #[default]
    Native,
    /// The real MetaDrive through `bridges/metadrive` (one process per env).
    Metadrive,
}

impl From<VehicleKind> for run_dir::VehicleKind {
    fn from(v: VehicleKind) -> Self {
        match v {
            VehicleKind::Native => Self::Native,
            VehicleKind::Metadrive => Self::Metadrive,
        }
    }
}
