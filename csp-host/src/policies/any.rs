//! The policy kinds by name, and one policy of any kind.

use super::{Actor, TrainPolicy, csp, hyper, lqr, pearl_mlp};

/// The policy kinds, as the CLI and `config.toml` name them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyKind {
    /// PEARL's tanh-Gaussian MLP on `[s, z]`.
    Pearl,
    /// The contextual symbolic policy.
    Csp,
    /// A hypernetwork of z generating a small policy network.
    Hyper,
    /// The oracle controller (not trained).
    Lqr,
}

impl PolicyKind {
    /// Every kind, in the order the CLI lists them.
    pub const ALL: [PolicyKind; 4] = [Self::Pearl, Self::Csp, Self::Hyper, Self::Lqr];

    /// The name (`pearl`, `csp`, `hyper`, `lqr`).
    pub const fn name(self) -> &'static str {
        match self {
            Self::Pearl => "pearl",
            Self::Csp => "csp",
            Self::Hyper => "hyper",
            Self::Lqr => "lqr",
        }
    }

    /// The kind of a name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// The valid names, comma separated.
    pub fn names() -> String {
        Self::ALL.map(Self::name).join(", ")
    }
}

impl std::fmt::Display for PolicyKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One policy of any kind. An enum rather than a trait object, so that export takes the CSP
/// policy by its type.
// One per agent and never in a collection, so the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug)]
pub enum AnyPolicy {
    /// PEARL's MLP.
    Pearl(pearl_mlp::PearlMlpPolicy),
    /// CSP.
    Csp(csp::CspPolicy),
    /// The hypernetwork.
    Hyper(hyper::HyperPolicy),
    /// The LQR oracle (not trained).
    Lqr(lqr::LqrOracle),
}

impl AnyPolicy {
    /// The rollout path.
    pub fn actor(&mut self) -> &mut dyn Actor {
        match self {
            Self::Pearl(p) => p,
            Self::Csp(p) => p,
            Self::Hyper(p) => p,
            Self::Lqr(p) => p,
        }
    }

    /// The training path (`None` for the oracle).
    pub fn trainable(&self) -> Option<&dyn TrainPolicy> {
        match self {
            Self::Pearl(p) => Some(p),
            Self::Csp(p) => Some(p),
            Self::Hyper(p) => Some(p),
            Self::Lqr(_) => None,
        }
    }

    /// The training path, mutable (`None` for the oracle).
    pub fn trainable_mut(&mut self) -> Option<&mut dyn TrainPolicy> {
        match self {
            Self::Pearl(p) => Some(p),
            Self::Csp(p) => Some(p),
            Self::Hyper(p) => Some(p),
            Self::Lqr(_) => None,
        }
    }

    /// The kind.
    pub fn kind(&self) -> PolicyKind {
        match self {
            Self::Pearl(_) => PolicyKind::Pearl,
            Self::Csp(_) => PolicyKind::Csp,
            Self::Hyper(_) => PolicyKind::Hyper,
            Self::Lqr(_) => PolicyKind::Lqr,
        }
    }
}
