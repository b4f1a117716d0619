#!/usr/bin/env bash
# Bring a SocketCAN interface up for ODrive axes (CANSimple, 1 Mbit/s):
#   can-up.sh [IFACE]        (default can0; BITRATE=... to override 1000000)
# restart-ms 100: the controller leaves bus-off by itself 100 ms after it
# got there (a cable pulled and put back), instead of staying off until
# someone runs `ip link` by hand.  Run as root (fleetctl-can@.service does).
set -euo pipefail

iface="${1:-can0}"
bitrate="${BITRATE:-1000000}"

if [[ ! "$iface" =~ ^[A-Za-z0-9_.-]{1,15}$ ]]; then
    echo "can-up.sh: interface name '$iface' is not a network interface name" >&2
    exit 2
fi
if [[ ! "$bitrate" =~ ^[0-9]+$ ]] || (( bitrate < 10000 || bitrate > 1000000 )); then
    echo "can-up.sh: BITRATE '$bitrate' must be 10000..1000000 bit/s (ODrive: 1000000)" >&2
    exit 2
fi

ip link set "$iface" down
ip link set "$iface" type can bitrate "$bitrate" restart-ms 100
ip link set "$iface" txqueuelen 1000
ip link set "$iface" up
echo "can-up.sh: $iface up at $bitrate bit/s, restart-ms 100"
