//! flexjoint's topics over iceoryx2: what a process (or a real joint driver) links to speak them.
//!
//! - [`services`]: service names, QoS, the instance namespace and one opener per service.
//! - [`runtime_dir`]: the owner-only runtime directory of the iceoryx2 registries and instance locks.
//! - [`events`]: text events (start, stop, faults) on stderr and on the events topic.
//!
//! The sample layouts themselves are `flexjoint_msgs::samples` (with its `iceoryx2` feature,
//! which this crate turns on); with `flexjoint-msgs`, this crate is all a driver in Rust links (no
//! config file, no histograms, no JSON). A process of the stack does, in this order:
//! ```no_run
//! use flexjoint_ipc::services;
//! let instance = services::Instance::new("flexjoint")?;
//! let node = instance.create_node("controller")?;
//! let sensor = services::open_sensor(&node)?;
//! let subscriber = sensor.subscriber_builder().create()?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![warn(missing_docs)]

pub mod events;
pub mod runtime_dir;
pub mod services;

#[cfg(test)]
mod tests {
    use flexjoint_msgs::samples::*;
    use iceoryx2::prelude::ZeroCopySend;

    fn name<T: ZeroCopySend>() -> &'static str {
        // SAFETY: type_name only returns the string given to the derive.
        unsafe { <T as ZeroCopySend>::type_name() }
    }

    /// iceoryx2 matches a service's payload by this name: changing a layout without bumping its
    /// version would let old and new processes exchange garbage.
    #[test]
    fn type_names_are_stable_and_versioned() {
        assert_eq!(name::<JointSensorSample>(), "flexjoint::JointSensorSample_v2");
        assert_eq!(name::<MotorCommand>(), "flexjoint::MotorCommand_v2");
        assert_eq!(name::<ControllerState>(), "flexjoint::ControllerState_v3");
        assert_eq!(name::<PlantTruth>(), "flexjoint::PlantTruth_v3");
        assert_eq!(name::<TimingSummary>(), "flexjoint::TimingSummary_v1");
        assert_eq!(name::<LogEvent>(), "flexjoint::LogEvent_v2");
        assert_eq!(name::<ParameterRequest>(), "flexjoint::ParameterRequest_v1");
        assert_eq!(name::<ParameterReply>(), "flexjoint::ParameterReply_v1");
        assert_eq!(name::<ParameterState>(), "flexjoint::ParameterState_v2");
    }

    /// The declaration's own type name and layout (what `flexjoint contract` prints for drivers in
    /// other languages) are iceoryx2's.
    #[test]
    fn the_declared_type_names_and_layouts_are_iceoryx2s() {
        use flexjoint_msgs::msg::Message;
        fn check<T: ZeroCopySend + Message>() {
            assert_eq!(T::TYPE_NAME, name::<T>());
            assert_eq!((T::SIZE, T::ALIGN), (std::mem::size_of::<T>(), std::mem::align_of::<T>()));
            let fields: usize = T::FIELDS.iter().map(|f| f.size).sum();
            assert!(fields <= T::SIZE, "{}: fields {fields} B in {} B", T::TYPE_NAME, T::SIZE);
            for w in T::FIELDS.windows(2) {
                assert!(
                    w[0].offset + w[0].size <= w[1].offset,
                    "{}: {} overlaps {}",
                    T::TYPE_NAME,
                    w[0].name,
                    w[1].name
                );
            }
        }
        check::<JointSensorSample>();
        check::<MotorCommand>();
        check::<ControllerState>();
        check::<PlantTruth>();
        check::<TimingSummary>();
        check::<ParameterState>();
    }
}
