<?xml version="1.0"?>
<!--
etmav's plan link: the event-triggered MPC's planner and executors (Casau et al.), as MAVLink 2.

Message ids: the block 130000 - 130099 (three used). It is free: mavlink/mavlink's all.xml hands out
dialect ranges in order from 52000 up and keeps new ones below 60000 (csAirLink 52000-52099,
reserved 52100-52499, marsh 52500-52599, stemstudios 52600-52649); the only ranges above are
storm32's 60000-60049 and AVSSUAS's 60050-60099; and no file in message_definitions/v1.0 (the
dialects in all.xml, and auterion, marine, rosflight, RMUS, SKYRON, PARROT, px4_custom, ...)
defines a message above 60099. Ids above 65535 exist only in MAVLink 2 (24-bit ids), which this
link requires; their low 16 bits (64464 - 64563) are free as well, so a receiver that drops the
high byte cannot mistake them for another dialect's message.

Times are seconds on the controller's time base, states (position m, velocity m/s, acceleration
m/s^2) on one NED axis. Every number that reproduces the plan's x*(tau), u*(tau) is a double:
float32 would move the trajectory.
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ETMAV_AXIS">
      <description>The axis of a plan or an event report: the vehicle is three triple integrators, one per NED axis.</description>
      <entry value="0" name="ETMAV_AXIS_NORTH">
        <description>North.</description>
      </entry>
      <entry value="1" name="ETMAV_AXIS_EAST">
        <description>East.</description>
      </entry>
      <entry value="2" name="ETMAV_AXIS_DOWN">
        <description>Down.</description>
      </entry>
    </enum>
    <enum name="ETMAV_EVENT_REASON">
      <description>Why the executor asks for a plan.</description>
      <entry value="0" name="ETMAV_EVENT_REASON_START">
        <description>The first plan of a leg: not an event of the hybrid system.</description>
      </entry>
      <entry value="1" name="ETMAV_EVENT_REASON_DELTA">
        <description>The state left the delta-tube around the plan: |x - x*(tau)| &gt;= delta.</description>
      </entry>
      <entry value="2" name="ETMAV_EVENT_REASON_TIMER">
        <description>The plan's timer ran out: tau &gt;= eta (also every period of periodic MPC).</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="130000" name="ETMAV_EVENT_REPORT">
      <description>Executor to planner: the trigger fired (or a leg starts) on one axis; the planner answers with a plan of the same axis.</description>
      <field type="uint8_t" name="vehicle">System id of the vehicle whose executor reports.</field>
      <field type="uint8_t" name="axis" enum="ETMAV_AXIS">Axis.</field>
      <field type="uint32_t" name="plan_seq">Sequence number of the plan the executor was flying (0: none yet).</field>
      <field type="double" name="time" units="s">Time of the sample that fired the trigger.</field>
      <field type="double[3]" name="x">State at the event: position (m), velocity (m/s), acceleration (m/s^2).</field>
      <field type="uint8_t" name="reason" enum="ETMAV_EVENT_REASON">Why the trigger fired.</field>
    </message>
    <message id="130001" name="ETMAV_PLAN_MINTIME">
      <description>Planner to executor: a minimum-time (bang-bang) plan, x*(tau) integrated arc by arc from x_hat at constant jerk jerk_sign[k] * max_jerk.</description>
      <field type="uint8_t" name="vehicle">System id of the vehicle the plan is for.</field>
      <field type="uint8_t" name="axis" enum="ETMAV_AXIS">Axis.</field>
      <field type="uint32_t" name="seq">Sequence number of the plan (per axis, from 1).</field>
      <field type="double" name="t0" units="s">Start time: tau = t - t0.</field>
      <field type="uint8_t" name="q">Mode q of the plan.</field>
      <field type="uint8_t" name="p">Mode p the plan leads to: the edge (q, p) of the mode graph.</field>
      <field type="double[3]" name="x_hat">Start state x_hat (the sampled state the plan starts from): position (m), velocity (m/s), acceleration (m/s^2).</field>
      <field type="double" name="eta" units="s">Timer bound eta: the executor reports a timer event at tau &gt;= eta.</field>
      <field type="double" name="duration" units="s">Minimum time T: the plan reaches the origin at tau = T and stays there.</field>
      <field type="double" name="max_jerk" units="m/s/s/s">Jerk bound U of the axis.</field>
      <field type="double[2]" name="switch_times" units="s">Switch times from the start, ascending, inside (0, T); the first arcs - 1 are used, the rest 0.</field>
      <field type="uint8_t" name="arcs">Number of arcs, 1 to 3 (switches + 1).</field>
      <field type="int8_t[3]" name="jerk_sign">Jerk on arc k is jerk_sign[k] * max_jerk (-1, 0 or 1; 0 only for the plan at the origin); unused entries 0.</field>
    </message>
    <message id="130002" name="ETMAV_PLAN_LQR">
      <description>Planner to executor: an LQR plan, x*(tau) = exp((A - BK) tau) x_hat, u*(tau) = -K x*(tau), with the gain named by its fingerprint (both ends build it from their configuration).</description>
      <field type="uint8_t" name="vehicle">System id of the vehicle the plan is for.</field>
      <field type="uint8_t" name="axis" enum="ETMAV_AXIS">Axis.</field>
      <field type="uint32_t" name="seq">Sequence number of the plan (per axis, from 1).</field>
      <field type="double" name="t0" units="s">Start time: tau = t - t0.</field>
      <field type="uint8_t" name="q">Mode q of the plan.</field>
      <field type="uint8_t" name="p">Mode p the plan leads to: the edge (q, p) of the mode graph.</field>
      <field type="double[3]" name="x_hat">Start state x_hat: position (m), velocity (m/s), acceleration (m/s^2).</field>
      <field type="double" name="eta" units="s">Timer bound eta (tau_bar).</field>
      <field type="uint32_t" name="gain">Fingerprint of the gain: the first 4 bytes (little-endian) of BLAKE2b over A, B and K as little-endian doubles.</field>
    </message>
  </messages>
</mavlink>
