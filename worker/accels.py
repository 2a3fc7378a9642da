"""The worker side of the accel cache.

A warm worker keeps recently used accels in memory (``worker.protocol.LRU``) and
neither fetches nor deserializes them per tile.  On a miss it reads the
serialized bytes from Redis (``core.accel.serialize``: header with version,
dtype/shape table, checksum); a corrupt or foreign entry is dropped and
rebuilt.  A missing accel is built by exactly one worker: the one that
takes the build lock (a key with a TTL, renewed while it builds); the others
poll until the bytes appear, or take the lock themselves if it expires
because its holder died.  A build, or a wait for one, stops once its render is
no longer live (``render_gone``: cancelled, failed or expired): nothing is
stored, the lock is released, and a worker whose render still wants the
accel takes the lock and builds it.
"""

from __future__ import annotations

import logging
import secrets
import time

from worker.protocol import LRU

log = logging.getLogger("adagrid.worker")

#: KEYS[1] lock, ARGV[1] token: delete the lock only if we still hold it.
RELEASE_LUA = """
if redis.call('GET', KEYS[1]) == ARGV[1] then return redis.call('DEL', KEYS[1]) end
return 0
"""

#: A render has its accel: keep, beside the accel, the owners whose
#: renders had it and the seconds its build took, and give the render's state
#: the facts service.store.render_public tells its owner from (issue 16, item
#: 5: a tenant learns nothing of another tenant's use of the cache).
#:
#: KEYS: 1 owners set, 2 build seconds, 3 the accel, 4 the render state hash,
#: 5 (optional) the metrics hash: the render's first fact counts ``cache:miss``
#: (a build) or ``cache:hit`` there, once per render however many slots it has.
#: ARGV: 1 the build's seconds when this render built the accel (run in the
#: transaction that stores it: a new accel, whose owners restart with the
#: builder's), else "", 2 the accel's TTL s.  The owner is the state's.
#: State: a build sets cache_hit "0" and build_s; otherwise cache_hit "1" unless
#: already set, and, when the accel is new to the owner, owner_new "1" and
#: accel_build_s.  Returns 1 when the accel was new to the owner.
OWNER_LUA = """
if ARGV[1] ~= '' then
  redis.call('SET', KEYS[2], ARGV[1], 'EX', ARGV[2])
  redis.call('DEL', KEYS[1])
end
local owner = redis.call('HGET', KEYS[4], 'owner')
if not owner then return 0 end
local new = redis.call('SADD', KEYS[1], owner)
local ttl = redis.call('PTTL', KEYS[3])
if ttl > 0 then redis.call('PEXPIRE', KEYS[1], ttl) else redis.call('EXPIRE', KEYS[1], ARGV[2]) end
if ARGV[1] ~= '' then
  if KEYS[5] and redis.call('HEXISTS', KEYS[4], 'cache_hit') == 0 then
    redis.call('HINCRBY', KEYS[5], 'cache:miss', 1)
  end
  redis.call('HSET', KEYS[4], 'cache_hit', '0', 'build_s', ARGV[1])
else
  if redis.call('HSETNX', KEYS[4], 'cache_hit', '1') == 1 and KEYS[5] then
    redis.call('HINCRBY', KEYS[5], 'cache:hit', 1)
  end
  if new == 1 then
    redis.call('HSET', KEYS[4], 'owner_new', '1', 'accel_build_s', redis.call('GET', KEYS[2]) or '0')
  end
end
return new
"""

_POLL_S = 0.05  #: how often a waiting worker looks for the accel another builds
WATCH_S = 0.2  #: a build reads its render's status at most this often (one HGET)


def render_gone(redis, state_key: str, live, every_s: float = WATCH_S):
    """A ``cancelled`` callable for core's build_accel: true once the render's
    status (field ``status`` of hash ``state_key``) is not one of ``live``
    (cancelled, failed, or the hash gone).  Asked between build phases, it
    reads Redis at most every ``every_s`` (else answers from its last read),
    and stays true once true."""
    last = {"at": -float("inf"), "gone": False}

    def cancelled() -> bool:
        now = time.monotonic()
        if not last["gone"] and now - last["at"] >= every_s:
            status = redis.hget(state_key, "status")
            last["at"], last["gone"] = now, status is None or status.decode() not in live
        return last["gone"]

    return cancelled


def record_owner(redis, spec: dict, build_s: float | None = None, client=None):
    """Run OWNER_LUA for the render of ``spec``: ``build_s`` when it built the
    accel (on ``client``, the transaction storing it), else None."""
    keys = spec["keys"]
    script = redis.register_script(OWNER_LUA)
    names = [keys["accel_owners"], keys["accel_build_s"], keys["accel"], keys["state"]]
    if "metrics" in spec:  # the service asked for counts (service/metrics.py)
        names.append(keys["metrics"])
    return script(keys=names, args=["" if build_s is None else repr(float(build_s)), int(spec["accel_ttl_s"])],
                  client=client)


def fetch_or_build(redis, spec: dict, scene, cache: LRU, leases, on_build=None, live=None, on_store=None,
                   stopping=None):
    """The accel of ``spec`` -> ``(accel, built, build_s)``.

    ``on_build()`` is called by the one worker that builds, before it builds.
    ``live``: the render statuses that still want the accel; once the
    render (``spec["keys"]["state"]``) has another, the build or the wait for
    another worker's build stops with core.errors.Cancelled, storing nothing
    (``render_gone``).  None: never stop.  ``stopping``, an Event, stops them
    the same way once set (the worker's warm shutdown: the lock goes to
    another worker rather than holding the exit for a whole build).  ``on_store(pipe, build_s)`` adds
    commands to the transaction that stores a build (``record_owner``), so
    they land with the accel."""
    from core import CorruptAccel, accel_from_bytes, accel_to_bytes, build_accel, stop_if

    keys = spec["keys"]
    gone = None if live is None else render_gone(redis, keys["state"], live)
    cancelled = gone if stopping is None else (lambda: stopping.is_set() or (gone is not None and gone()))
    key, lock = keys["accel"], keys["accel_lock"]
    s = cache.get(key)
    if s is not None:
        return s, False, 0.0
    ttl_s = float(spec["lease_s"])
    token = secrets.token_hex(8)
    release = redis.register_script(RELEASE_LUA)
    while True:
        data = redis.get(key)
        if data is not None:
            try:
                s = accel_from_bytes(data)
                if s.scene_hash != spec["content_hash"] or s.kind != spec["kind"]:
                    raise CorruptAccel(f"entry holds {s.kind} of scene {s.scene_hash}")
                if s.params != spec["params"]:  # the header carries the build parameters
                    raise CorruptAccel(f"entry was built with {s.params}, not {spec['params']}")
            except CorruptAccel as err:
                log.warning("accel %s is corrupt or foreign (%s): dropping and rebuilding", key, err)
                redis.delete(key)
            else:
                cache.put(key, s)
                return s, False, 0.0
        if redis.set(lock, token, nx=True, px=max(1, int(ttl_s * 1000))):
            try:
                with leases.hold(redis, lock, ttl_s):
                    if redis.exists(key):  # written while we took the lock
                        continue
                    if on_build is not None:
                        on_build()
                    t0 = time.perf_counter()
                    s = build_accel(scene, spec["kind"], cancelled=cancelled, **spec["params"])
                    build_s = time.perf_counter() - t0
                    pipe = redis.pipeline(transaction=True)
                    pipe.set(key, accel_to_bytes(s), ex=int(spec["accel_ttl_s"]))
                    if on_store is not None:
                        on_store(pipe, build_s)
                    pipe.execute()
            finally:
                release(keys=[lock], args=[token])
            cache.put(key, s)
            return s, True, build_s
        stop_if(cancelled, f"the wait for accel {key}, which another worker builds")
        time.sleep(_POLL_S)
