<?xml version="1.0"?>
<!-- A three-finger hand: a palm, a thumb and two fingers, each finger two links. -->
<robot name="tri">
  <link name="palm">
    <collision>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><box size="0.08 0.03 0.08"/></geometry>
    </collision>
  </link>
  <link name="index_prox">
    <collision><origin xyz="0 0 0.02" rpy="0 0 0"/><geometry><capsule radius="0.009" length="0.03"/></geometry></collision>
  </link>
  <link name="index_tip">
    <collision><origin xyz="0 0 0.015" rpy="0 0 0"/><geometry><capsule radius="0.008" length="0.02"/></geometry></collision>
  </link>
  <link name="middle_prox">
    <collision><origin xyz="0 0 0.02" rpy="0 0 0"/><geometry><capsule radius="0.009" length="0.03"/></geometry></collision>
  </link>
  <link name="middle_tip">
    <collision><origin xyz="0 0 0.015" rpy="0 0 0"/><geometry><capsule radius="0.008" length="0.02"/></geometry></collision>
  </link>
  <link name="thumb_prox">
    <collision><origin xyz="0 0 0.02" rpy="0 0 0"/><geometry><capsule radius="0.009" length="0.03"/></geometry></collision>
  </link>
  <link name="thumb_tip">
    <collision><origin xyz="0 0 0.015" rpy="0 0 0"/><geometry><capsule radius="0.008" length="0.02"/></geometry></collision>
  </link>

  <!-- Fingers flex about -x, towards -y (the palm side). -->
  <joint name="index_mcp" type="revolute">
    <parent link="palm"/><child link="index_prox"/>
    <origin xyz="0.02 0 0.085" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.6" effort="1" velocity="1"/>
  </joint>
  <joint name="index_pip" type="revolute">
    <parent link="index_prox"/><child link="index_tip"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.6" effort="1" velocity="1"/>
  </joint>
  <joint name="middle_mcp" type="revolute">
    <parent link="palm"/><child link="middle_prox"/>
    <origin xyz="-0.02 0 0.085" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.6" effort="1" velocity="1"/>
  </joint>
  <joint name="middle_pip" type="revolute">
    <parent link="middle_prox"/><child link="middle_tip"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="1.6" effort="1" velocity="1"/>
  </joint>
  <!-- The thumb sits on the palm side, pointing up, and flexes towards +y (towards the fingers). -->
  <joint name="thumb_cmc" type="revolute">
    <parent link="palm"/><child link="thumb_prox"/>
    <origin xyz="0 -0.06 0.02" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0" upper="1.2" effort="1" velocity="1"/>
  </joint>
  <joint name="thumb_ip" type="revolute">
    <parent link="thumb_prox"/><child link="thumb_tip"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0" upper="1.4" effort="1" velocity="1"/>
  </joint>
</robot>
