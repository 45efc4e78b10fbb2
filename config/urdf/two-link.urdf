<?xml version="1.0"?>
<!--
  A planar two-link arm in the vertical plane, small enough to check by hand (flexjoint, issue #18).

  Frames: the base's z is up (gravity -z). joint1's origin rpy = (pi/2, 0, 0) turns the joint frame
  so that its x is the base's x, its y the base's z (up) and its z the base's -y: both joint axes
  are that z, so the arm moves in the base's x-z plane and the joint frame's x-y plane is the
  textbook's plane (x along the link at q = 0, y up). q1 is measured from the horizontal, q2 from
  link 1; positive q turns counter-clockwise seen from the base's -y.

  Link i: length l_i, mass m_i, centre of mass at l_ci along its x, rotational inertia I_i about
  the centre of mass and the joint axis (the other two moments only keep the tensor physical):
      l1 = 0.5 m, m1 = 2 kg, lc1 = 0.25 m, I1 = 0.05 kg m^2
      l2 = 0.5 m, m2 = 1 kg, lc2 = 0.25 m, I2 = 0.02 kg m^2
  The tip is a massless frame at the end of link 2 (a fixed joint, folded into link 2).

  By hand (e.g. M. W. Spong, S. Hutchinson, M. Vidyasagar, Robot Modeling and Control, 2006, §7.4.1):
      M11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2 = 0.5075 + 0.25 cos q2
      M12 = m2 (lc2^2 + l1 lc2 cos q2) + I2                           = 0.0825 + 0.125 cos q2
      M22 = m2 lc2^2 + I2                                             = 0.0825
      g1  = (m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1 + q2)          = g (cos q1 + 0.25 cos(q1 + q2))
      g2  = m2 lc2 g cos(q1 + q2)                                      = 0.25 g cos(q1 + q2)
      C q' = h [-(2 q1' q2' + q2'^2), q1'^2],  h = m2 l1 lc2 sin q2    = 0.125 sin q2
  arm/tests/two_link.rs checks these formulas against the model read from this file.
-->
<robot name="two_link">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="50" velocity="5"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="2"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="20" velocity="5"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
