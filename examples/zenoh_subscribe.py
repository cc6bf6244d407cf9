"""Every robot's sensor samples, from any host: python3 zenoh_subscribe.py ENDPOINT [ZENOH_CONFIG] [COUNT]"""
import json, sys, zenoh

config = zenoh.Config.from_file(sys.argv[2]) if len(sys.argv) > 2 and sys.argv[2] else zenoh.Config()
config.insert_json5("mode", '"client"')
config.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
config.insert_json5("scouting/multicast/enabled", "false")
count = int(sys.argv[3]) if len(sys.argv) > 3 else None
with zenoh.open(config) as session:
    subscriber = session.declare_subscriber("phototaxis/*/sample")  # undeclared when dropped
    for n, sample in enumerate(subscriber, 1):
        s = json.loads(sample.payload.to_bytes())  # the SensorSample schema of docs/fleet.md
        print(sample.key_expr, sample.encoding, s["seq"], s["episode"], s["readings"], flush=True)
        if n == count:
            break
