#!/bin/sh
# compose.yaml's one-shot `credentials` service (skidsim/services image), before every other
# service: makes the run's credentials on first use and the output folder, both owned by the
# user the run is for. Mounts (compose.yaml):
#   /project/compose.yaml  read-only: its owner is the user, unless SKIDSIM_USER=uid:gid says
#   /project/out           ./out, given to the user when the engine just made it (root-owned)
#   /outroot               $SKIDSIM_OUT_ROOT; /outroot/$SKIDSIM_RUN_ID is made for the run
#   /store                 $SKIDSIM_CREDENTIALS_DIR: one folder per identity
# The credentials are made again when they were made for other participants than
# $SKIDSIM_PARTICIPANTS or are older than 20 days (they are valid for 30).
set -eu
participants=${SKIDSIM_PARTICIPANTS:?}
run_id=${SKIDSIM_RUN_ID:?}
owner=${SKIDSIM_USER:-}
[ -n "$owner" ] || owner=$(stat -c %u:%g /project/compose.yaml)
case $owner in
    *[!0-9:]*|:*|*:|*:*:*|"") echo "credentials: SKIDSIM_USER must be uid:gid, not '$owner'" >&2; exit 2 ;;
    *:*) ;;
    *) owner=$owner:$owner ;;
esac
case $run_id in
    *[!A-Za-z0-9_-]*|"") echo "credentials: SKIDSIM_RUN_ID '$run_id' may hold letters, digits, '-' and '_' only" >&2; exit 2 ;;
esac

# The participants the credentials in /store were made for, as one NAME=ROLE,... line.
made_for() {
    tr -d ' \n\t"' </store/time-master/identity.json 2>/dev/null \
        | sed -n 's/.*participants:\[\([^]]*\)\].*/\1/p'
}
if [ "$(made_for)" = "$participants" ] && [ -z "$(find /store/time-master/cert.pem -mtime +20 2>/dev/null)" ]; then
    echo "credentials: using those in \$SKIDSIM_CREDENTIALS_DIR (made for $participants)"
else
    # skidsim credentials writes a new folder; its identities then replace the store's contents
    # (the folders stay: other containers' mounts may already point at them).
    rm -rf /store/.new
    skidsim credentials /store/.new --participants "$participants" >/dev/null
    for d in /store/.new/*/; do
        name=$(basename "$d")
        mkdir -p "/store/$name"
        find "/store/$name" -mindepth 1 -delete
        cp -p "$d"* "/store/$name/"
        chmod 700 "/store/$name"
    done
    rm -rf /store/.new
    echo "credentials: made for $participants in \$SKIDSIM_CREDENTIALS_DIR ($(cd /store && echo */ | tr -d /))"
fi
chmod 700 /store
chown -R "$owner" /store

# The output folder of the run, and the folders above it the engine made for the mounts.
mkdir -p "/outroot/$run_id"
chown -R "$owner" "/outroot/$run_id"
for d in /outroot /project/out; do
    [ "$(stat -c %u "$d")" != 0 ] || chown "$owner" "$d"
done
echo "credentials: the run writes as $owner"
