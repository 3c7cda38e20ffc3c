<mujoco model="unimal">
  <compiler angle="degree"/>
  <option timestep=".005"><flag filterparent="disable"/></option>
  <default>
    <motor ctrlrange="-1 1" ctrllimited="true"/>
    <default class="normal_joint">
      <joint type="hinge" damping="1" stiffness="1" armature="1" limited="true" range="-120 120" solimplimit="0 0.99 0.01"/>
    </default>
    <default class="free"><joint limited="false" damping="0" armature="0" stiffness="0"/></default>
    <geom type="capsule" condim="3" friction="0.7 0.1 0.1"/>
  </default>
  <worldbody>
    <body name="torso/0" pos="0 0 0.75">
      <joint name="root" type="free" class="free"/>
      <geom name="torso/0" type="sphere" size="0.1" density="600"/>
      <body name="limb/0" pos="0.1 0.0 0.0">
        <joint name="limbx/0" type="hinge" class="normal_joint" range="-30 30" pos="-0.05 0.0 0.0" axis="0.0 0.0 1.0"/>
        <geom name="limb/0" type="capsule" fromto="0.0 0.0 0.0 0.35 0.0 0.0" size="0.05" density="900"/>
        <body name="limb/1" pos="0.35 0.0 -0.05">
          <joint name="limbx/1" type="hinge" class="normal_joint" range="-30 0" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
          <joint name="limby/1" type="hinge" class="normal_joint" range="0 60" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
          <geom name="limb/1" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.25" size="0.05" density="900"/>
          <body name="limb/2" pos="0.0 0.0 -0.3">
            <joint name="limby/2" type="hinge" class="normal_joint" range="-45 0" pos="0.0 0.0 0.05" axis="0.0 1.0 0.0"/>
            <geom name="limb/2" type="capsule" fromto="0.0 0.0 0.0 0.15 0.0 -0.15" size="0.05" density="900"/>
          </body>
        </body>
      </body>
      <body name="limb/3" pos="0.0 0.0 -0.1">
        <joint name="limbx/3" type="hinge" class="normal_joint" range="-60 60" pos="0.0 0.0 0.05" axis="1.0 0.0 0.0"/>
        <geom name="limb/3" type="capsule" fromto="0.0 0.0 0.0 0.0 0.0 -0.35" size="0.05" density="900"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor joint="limbx/0" gear="150" name="limbx/0"/>
    <motor joint="limbx/1" gear="200" name="limbx/1"/>
    <motor joint="limby/1" gear="200" name="limby/1"/>
    <motor joint="limby/2" gear="300" name="limby/2"/>
    <motor joint="limbx/3" gear="250" name="limbx/3"/>
  </actuator>
</mujoco>
