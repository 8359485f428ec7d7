//! ROS 2 spoken natively, with no ROS installation: the CDR wire format, the pinned set of
//! message types a UGV publishes and consumes, the zenoh keys and attachments of rmw_zenoh and
//! of zenoh-bridge-ros2dds, and the paper's UGV observation built from those messages.

pub mod cdr;
pub mod drive;
pub mod keys;
pub mod msgs;
pub mod observation;
pub mod ugv;
