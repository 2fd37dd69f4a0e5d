<?xml version="1.0"?>
<mavlink>
  <!-- AMPE dialect: timed-plan and data-custody messages for cooperative data collection. -->
  <!-- Everything standard (mission protocol, telemetry, commands) comes from common.xml;   -->
  <!-- this file adds only what the standard lacks.                                         -->
  <!-- Message id range 44500 - 44599: clear of common (0-12999), ardupilotmega (11000s),   -->
  <!-- uAvionix (10001-10999), icarous (42000s), cubepilot (50000s), csAirLink (52000s),    -->
  <!-- storm32 (60000s) and the test dialects (17000s).                                     -->
  <include>common.xml</include>
  <version>1</version>
  <dialect>0</dialect>
  <enums>
    <enum name="AMPE_PLAN_METHOD">
      <description>Which crude planner produced a plan.</description>
      <entry value="0" name="AMPE_PLAN_METHOD_UNKNOWN">
        <description>Not stated.</description>
      </entry>
      <entry value="1" name="AMPE_PLAN_METHOD_MILP">
        <description>Mixed-integer linear program (thesis 5.2).</description>
      </entry>
      <entry value="2" name="AMPE_PLAN_METHOD_TEMPORAL">
        <description>Fast temporal planner (thesis 5.1).</description>
      </entry>
      <entry value="3" name="AMPE_PLAN_METHOD_COMBINED">
        <description>Temporal planner seeded into the MILP.</description>
      </entry>
      <entry value="4" name="AMPE_PLAN_METHOD_MANUAL">
        <description>Written by an operator.</description>
      </entry>
    </enum>
    <enum name="AMPE_CUSTODY_EVENT">
      <description>What happened to a data message at a custody step (delay-tolerant network).</description>
      <entry value="0" name="AMPE_CUSTODY_EVENT_COLLECTED">
        <description>The holder read the message from a sensor node.</description>
      </entry>
      <entry value="1" name="AMPE_CUSTODY_EVENT_HANDED_OVER">
        <description>The holder passed the message to the next holder.</description>
      </entry>
      <entry value="2" name="AMPE_CUSTODY_EVENT_ACKNOWLEDGED">
        <description>The next holder confirmed it took custody.</description>
      </entry>
      <entry value="3" name="AMPE_CUSTODY_EVENT_REFUSED_FULL">
        <description>The next holder refused: its buffer is full.</description>
      </entry>
      <entry value="4" name="AMPE_CUSTODY_EVENT_TAKEN_EARLIER">
        <description>A sensor node's answer to a poll after its message left it: custody passed earlier to the holder named in holder_system_id, at time_ms.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="44500" name="AMPE_WAYPOINT_TIME">
      <description>Planned arrival time of one mission item: the timing the standard mission protocol cannot carry. Sent after the mission upload, one per timed item.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint32_t" name="plan_id">Plan this timing belongs to.</field>
      <field type="uint16_t" name="seq">Mission item sequence number (MISSION_ITEM_INT.seq).</field>
      <field type="uint32_t" name="arrival_time_ms" units="ms">Planned arrival at the item, mission time (ms since mission start).</field>
      <field type="uint32_t" name="hold_time_ms" units="ms">Planned time spent at the item after arrival (ms).</field>
    </message>
    <message id="44501" name="AMPE_PLAN_SUMMARY">
      <description>What a plan holds, so both ends can check that the vehicle flies the plan the ground station sent.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint32_t" name="plan_id">Plan identifier.</field>
      <field type="uint16_t" name="item_count">Number of mission items, home included.</field>
      <field type="uint32_t" name="mission_crc32">CRC-32 (IEEE) of the canonical byte form of the mission items.</field>
      <field type="uint32_t" name="makespan_ms" units="ms">Planned mission completion time, mission time (ms since mission start).</field>
      <field type="uint8_t" name="method" enum="AMPE_PLAN_METHOD">Planner that produced the plan.</field>
    </message>
    <message id="44502" name="AMPE_CUSTODY_REPORT">
      <description>A data-custody event, reported by the holder of a data message.</description>
      <field type="uint32_t" name="message_id">Data message identifier (CRC-32 of its name).</field>
      <field type="uint16_t" name="node_index">Index of the originating sensor node in the scenario.</field>
      <field type="uint8_t" name="holder_system_id">MAVLink system ID of the reporting holder.</field>
      <field type="uint8_t" name="event" enum="AMPE_CUSTODY_EVENT">What happened.</field>
      <field type="uint32_t" name="bits">Size of the data concerned, in bits (MAVLink defines no unit for a bit count).</field>
      <field type="uint32_t" name="time_ms" units="ms">When it happened, mission time (ms since mission start).</field>
    </message>
    <message id="44503" name="AMPE_PLAN_CHUNK">
      <description>One piece of a compact timed plan. A signed frame of this message is at most 270 bytes (10 header + 245 payload + 2 CRC + 13 signature), one Iridium SBD mobile-terminated message.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint32_t" name="plan_id">Plan identifier.</field>
      <field type="uint8_t" name="chunk_index">Index of this chunk, 0 .. chunk_count - 1.</field>
      <field type="uint8_t" name="chunk_count">Number of chunks in the plan.</field>
      <field type="uint8_t" name="len" units="bytes">Number of valid bytes in payload.</field>
      <field type="uint8_t[236]" name="payload">Chunk bytes; only the first len are valid.</field>
    </message>
    <message id="44504" name="AMPE_PLAN_CHUNK_ACK">
      <description>Which chunks of a plan have arrived, sent by the receiver so the sender repeats only the missing ones.</description>
      <field type="uint8_t" name="target_system">System ID.</field>
      <field type="uint8_t" name="target_component">Component ID.</field>
      <field type="uint32_t" name="plan_id">Plan identifier.</field>
      <field type="uint8_t" name="chunk_count">Number of chunks in the plan.</field>
      <field type="uint8_t[32]" name="received">Bitmap of received chunks: bit (i % 8) of byte (i / 8) is set when chunk i arrived.</field>
    </message>
  </messages>
</mavlink>
