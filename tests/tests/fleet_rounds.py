"""The attacker of tests/tests/fleet_learning.rs's router test, an independent Zenoh client
(eclipse-zenoh 1.10.2) holding one robot's key of the fleet, its own access control off:

  forge ENDPOINT CONFIG FLEET OWN VICTIM:INDEX,...
      every 50 ms until killed, for each VICTIM:INDEX, puts a round of INDEX with every
      weight 500 (finite and plausible: only its key and index give it away) on VICTIM's key (`phototaxis/VICTIM/fleet/FLEET`: the router must refuse
      it) and on its own (`phototaxis/OWN/fleet/FLEET`: the receiving gateways must refuse
      it), rounds 1, 2, 3, ... so that one would match any real round; prints `ready`, then
      every second `sent N seen M`, M the real rounds of the fleet it got (not its own)."""
import json, sys, time, zenoh


def forge(endpoint, path, fleet, own, victims):
    c = zenoh.Config.from_file(path)
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("access_control/enabled", "false")
    targets = [(v.split(":")[0], int(v.split(":")[1])) for v in victims.split(",")]
    with zenoh.open(c) as s:
        rounds = s.declare_subscriber(f"phototaxis/*/fleet/{fleet}")
        print("ready", flush=True)
        sent, seen, n, told = 0, 0, 0, time.time()
        while True:
            n += 1
            for victim, index in targets:
                for robot in (victim, own):
                    forged = {"stamp_ns": time.monotonic_ns(), "round": n % 400 + 1,
                              "weights": [500.0] * 15, "run": 0, "index": index,
                              "flags": 0, "reserved": 0}
                    s.put(f"phototaxis/{robot}/fleet/{fleet}", json.dumps(forged))
                    sent += 1
            while (sample := rounds.try_recv()) is not None:
                # A session hears its own puts too: those are not the fleet's.
                seen += json.loads(sample.payload.to_bytes())["weights"][0] != 500.0
            if time.time() - told >= 1.0:
                told = time.time()
                print(f"sent {sent} seen {seen}", flush=True)
            time.sleep(0.05)


{"forge": forge}[sys.argv[1]](*sys.argv[2:])
