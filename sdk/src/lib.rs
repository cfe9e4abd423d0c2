//! The guest SDK for lightplanner skill packs written in Rust.
//!
//! A skill is a type implementing [`Skill`]: a name, a description for the LLM, a typed
//! arguments struct (serde-deserialized, its JSON Schema derived with schemars, so the code and
//! the schema the planner validates against cannot drift) and a `run` function returning an
//! [`Outcome`]. [`export_pack!`] exports a list of skills as the component's `skill` interface.
//! The host's capabilities appear as plain safe functions in [`perception`], [`arm`],
//! [`evaluator`] and [`log`].
//!
//! ```
//! use lightplanner_sdk::{Outcome, Skill};
//!
//! lightplanner_sdk::skill_args! {
//!     /// Arguments of `wave`.
//!     pub struct WaveArgs {
//!         /// How many times to wave.
//!         times: u32,
//!     }
//! }
//!
//! pub struct Wave;
//! impl Skill for Wave {
//!     const NAME: &'static str = "wave";
//!     const DESCRIPTION: &'static str = "Wave the gripper.";
//!     type Args = WaveArgs;
//!     fn run(args: WaveArgs) -> Outcome {
//!         Outcome::success().with_feedback(format!("waved {} times", args.times))
//!     }
//! }
//!
//! lightplanner_sdk::export_pack!(Wave);
//!
//! let schema = lightplanner_sdk::parameters_schema::<WaveArgs>();
//! assert_eq!(schema["required"], lightplanner_sdk::json!(["times"]));
//! assert_eq!(schema["additionalProperties"], false);
//! # fn main() {}
//! ```

extern crate self as lightplanner_sdk;

mod args;
mod capabilities;
mod outcome;
mod schema;

pub use args::{IMAGE_HEIGHT, IMAGE_WIDTH, ObjectName, PixelBox};
pub use capabilities::{
    CapabilityError, Detection, GripperState, Pose, Vec3, arm, base, evaluator, faces, log, perception,
};
pub use outcome::Outcome;
pub use schema::parameters_schema;

/// Re-exported so a pack needs no direct dependency on them (and the versions always match).
pub use schemars::{self, JsonSchema};
pub use serde::{self, Deserialize, Serialize};
pub use serde_json::{self, Value, json};

/// The WIT package version this SDK was built against. It also travels inside every component
/// as the version in its export name (`lightplanner:skill/skill@0.2.0`).
pub const WIT_VERSION: &str = "0.2.0";

/// One skill a pack exports: what the LLM sees (name, description, the schema of `Args`) and
/// the code that runs once the host has validated the arguments against that schema.
pub trait Skill {
    /// The function name the LLM calls (e.g. `"pick"`).
    const NAME: &'static str;
    /// The description the LLM sees in its tool list.
    const DESCRIPTION: &'static str;
    /// The typed arguments; their JSON Schema is the skill's `parameters`.
    type Args: serde::de::DeserializeOwned + JsonSchema;
    /// Perform the skill. Expected failures are `Outcome::failed`, never a panic.
    fn run(args: Self::Args) -> Outcome;
}

/// Host-facing glue used by [`export_pack!`]; not part of the authoring API.
#[doc(hidden)]
pub mod __private {
    pub use crate::bindings;
    use crate::bindings::exports::lightplanner::skill::skill::SkillInfo;
    use crate::{Outcome, Skill};

    /// Describe skill `S` for `list-skills`.
    pub fn info<S: Skill>() -> SkillInfo {
        SkillInfo {
            name: S::NAME.to_string(),
            description: S::DESCRIPTION.to_string(),
            parameters: crate::parameters_schema::<S::Args>().to_string(),
        }
    }

    /// Deserialize `args` into `S::Args` and run `S`. The host validated `args` already, so a
    /// failure here means the schema and the type disagree: report it, do not trap.
    pub fn invoke<S: Skill>(args: &str) -> Outcome {
        match crate::serde_json::from_str::<S::Args>(args) {
            Ok(parsed) => S::run(parsed),
            Err(err) => Outcome::failed(format!("invalid arguments for {}: {err}", S::NAME)),
        }
    }

    /// The outcome for a name no skill of this pack has.
    pub fn unknown(name: &str) -> Outcome {
        Outcome::failed(format!("this pack has no skill named '{name}'"))
    }
}

/// The bindings generated from the newest WIT version (`wit/since_v0.2.0/`); the host-capability wrappers sit on top of them.
#[doc(hidden)]
pub mod bindings {
    wit_bindgen::generate!({
        path: "../wit/since_v0.2.0",
        world: "skill-pack",
        pub_export_macro: true,
        default_bindings_module: "lightplanner_sdk::bindings",
        runtime_path: "lightplanner_sdk::__wit_bindgen::rt",
    });
}

#[doc(hidden)]
pub use wit_bindgen as __wit_bindgen;

/// Declare a skill's arguments struct: derives `Deserialize` and `JsonSchema` through this
/// SDK's re-exports and rejects unknown fields (the schema gets `additionalProperties: false`).
/// Doc comments on the struct's fields become the parameter descriptions the LLM sees.
///
/// ```
/// lightplanner_sdk::skill_args! {
///     /// Arguments of `pick`.
///     pub struct PickArgs {
///         /// The object to pick up.
///         object: lightplanner_sdk::ObjectName,
///     }
/// }
/// let schema = lightplanner_sdk::parameters_schema::<PickArgs>();
/// assert_eq!(schema["properties"]["object"]["description"], "The object to pick up.");
/// ```
#[macro_export]
macro_rules! skill_args {
    ($(#[$meta:meta])* $vis:vis struct $name:ident { $($body:tt)* }) => {
        $(#[$meta])*
        #[derive($crate::Deserialize, $crate::JsonSchema)]
        #[serde(crate = "lightplanner_sdk::serde", deny_unknown_fields)]
        #[schemars(crate = "lightplanner_sdk::schemars")]
        $vis struct $name { $($body)* }
    };
}

/// Export the listed [`Skill`] types as this component's skill pack.
///
/// `export_pack!(Detect, Pick, Put);` implements `list-skills` (in the order given) and
/// `invoke` (dispatch by name) and exports them under the WIT version of this SDK.
#[macro_export]
macro_rules! export_pack {
    ($($skill:ty),+ $(,)?) => {
        #[doc(hidden)]
        pub struct __LightplannerPack;

        impl $crate::__private::bindings::exports::lightplanner::skill::skill::Guest for __LightplannerPack {
            fn list_skills() -> ::std::vec::Vec<$crate::__private::bindings::exports::lightplanner::skill::skill::SkillInfo> {
                ::std::vec![$($crate::__private::info::<$skill>()),+]
            }

            fn invoke(
                name: ::std::string::String,
                args: ::std::string::String,
            ) -> $crate::__private::bindings::lightplanner::skill::types::Outcome {
                let outcome = $(
                    if name == <$skill as $crate::Skill>::NAME {
                        $crate::__private::invoke::<$skill>(&args)
                    } else
                )+ {
                    $crate::__private::unknown(&name)
                };
                outcome.into_wit()
            }
        }

        $crate::__private::bindings::export!(__LightplannerPack with_types_in $crate::__private::bindings);
    };
}
