<?xml version="1.0"?>
<!-- swarm_dt: this project's MAVLink dialect. It includes common.xml the way
     ardupilotmega.xml does and adds only what no standard message covers:
     the DT round's uplink state, the global best, assistance requests and p2p exchange.
     Python bindings are generated from this file by pymavlink's mavgen (never hand-packed).

     Ids: messages 64200-64299 (64200 SWARM_STATE, 64201 SWARM_GBEST, 64202 SWARM_ASSIST_REQUEST);
     this dialect defines no MAV_CMD. No dialect in pymavlink's all.xml (nor ardupilotmega.xml)
     uses this block: all.xml's next free official block grows from 52100 below 60000, and
     storm32/AVSSUAS hold 60000-60099. Staying below 65536 keeps the ids valid in uint16 fields
     such as MESSAGE_INTERVAL.message_id. tests/uav_firmware_sim/test_dialect.py checks every id.
     A ground station decodes SWARM_* by name only with this XML (or all.xml plus this one). -->
<mavlink>
  <include>common.xml</include>
  <version>2</version>
  <dialect>42</dialect>
  <enums>
    <enum name="SWARM_STATE_FLAGS" bitmask="true">
      <description>Flags of a SWARM_STATE report.</description>
      <entry value="1" name="SWARM_STATE_FLAG_CONVERGED"><description>Agent is inside the convergence radius of the gbest region and stops uploading (DT modes).</description></entry>
      <entry value="2" name="SWARM_STATE_FLAG_TRAPPED"><description>The last PSO candidate was a trap (inside an obstacle, off the map, or the straight move crosses an obstacle).</description></entry>
      <entry value="4" name="SWARM_STATE_FLAG_ON_DETOUR"><description>Agent is flying a detour mission uploaded by the MEC.</description></entry>
      <entry value="8" name="SWARM_STATE_FLAG_RANDOM_WALK"><description>The last move was a random-walk step.</description></entry>
      <entry value="16" name="SWARM_STATE_FLAG_RETRY"><description>This frame is a retry of the round's upload (dt2/rw2).</description></entry>
    </enum>
    <enum name="SWARM_SYSTEM_ID">
      <description>System ids of one swarm_dt network. Vehicles use 1 .. SWARM_SYSTEM_ID_VEHICLE_MAX; the MEC's id lies outside that range and is not 255, the default of QGroundControl, MAVProxy and Mission Planner, so a ground station attached beside the MEC keeps its own identity.</description>
      <entry value="250" name="SWARM_SYSTEM_ID_VEHICLE_MAX"><description>Highest vehicle system id of one network (250 per network, as Skybrush; larger fleets use several networks).</description></entry>
      <entry value="254" name="SWARM_SYSTEM_ID_MEC"><description>The MEC (digital twin, ground side of the rounds): source of SWARM_GBEST and of the round tick SYSTEM_TIME, target of SWARM_STATE uplinks.</description></entry>
    </enum>
    <enum name="SWARM_ASSIST_REASON">
      <description>Why an agent asks the MEC for assistance.</description>
      <entry value="0" name="SWARM_ASSIST_REASON_TRAP"><description>PSO candidate lies in an obstacle region (Trap indicator = 1).</description></entry>
      <entry value="1" name="SWARM_ASSIST_REASON_REPAIR_FAILED"><description>Candidate repair failed; last valid position restored.</description></entry>
    </enum>
  </enums>
  <messages>
    <message id="64200" name="SWARM_STATE">
      <description>Agent to MEC (uplink) or to a peer (p2p): the agent's state (p_i^t, d_i^t) for coordination round `round`. One frame is one uplink transmission.</description>
      <field type="uint8_t" name="target_system">System ID of the receiver (MEC or peer); 0 = broadcast.</field>
      <field type="uint8_t" name="target_component">Component ID of the receiver.</field>
      <field type="uint32_t" name="round">Coordination round (iteration) t.</field>
      <field type="float" name="x" units="m">Local east position of the agent's grid cell centre.</field>
      <field type="float" name="y" units="m">Local north position of the agent's grid cell centre.</field>
      <field type="float" name="distance" units="m">Measured distance to the leak source, d_i^t (noisy).</field>
      <field type="float" name="pbest_x" units="m">Agent's personal best, east.</field>
      <field type="float" name="pbest_y" units="m">Agent's personal best, north.</field>
      <field type="float" name="pbest_distance" units="m">Distance measured at pbest.</field>
      <field type="uint8_t" name="flags" enum="SWARM_STATE_FLAGS" display="bitmask">State flags.</field>
    </message>
    <message id="64201" name="SWARM_GBEST">
      <description>MEC to agent (downlink), or peer-derived: the global best position selected on the synchronised twins for round `round`. Not bound to any agent id.</description>
      <field type="uint8_t" name="target_system">System ID of the agent.</field>
      <field type="uint8_t" name="target_component">Component ID of the agent.</field>
      <field type="uint32_t" name="round">Coordination round t.</field>
      <field type="float" name="x" units="m">Global best, local east.</field>
      <field type="float" name="y" units="m">Global best, local north.</field>
      <field type="float" name="distance" units="m">Synchronised distance reading at gbest.</field>
      <field type="int32_t" name="lat" units="degE7">Global best latitude (WGS-84).</field>
      <field type="int32_t" name="lon" units="degE7">Global best longitude (WGS-84).</field>
      <field type="float" name="estimate_x" units="m">MEC leak estimate (multilateration), east; NaN if none.</field>
      <field type="float" name="estimate_y" units="m">MEC leak estimate, north; NaN if none.</field>
    </message>
    <message id="64202" name="SWARM_ASSIST_REQUEST">
      <description>Agent to MEC: trapped, please plan a detour (answered with a mission upload).</description>
      <field type="uint8_t" name="target_system">System ID of the MEC.</field>
      <field type="uint8_t" name="target_component">Component ID of the MEC.</field>
      <field type="uint32_t" name="round">Coordination round t.</field>
      <field type="float" name="x" units="m">Agent position, east.</field>
      <field type="float" name="y" units="m">Agent position, north.</field>
      <field type="float" name="candidate_x" units="m">Rejected PSO candidate, east.</field>
      <field type="float" name="candidate_y" units="m">Rejected PSO candidate, north.</field>
      <field type="uint8_t" name="reason" enum="SWARM_ASSIST_REASON">Why assistance is requested.</field>
    </message>
  </messages>
</mavlink>
