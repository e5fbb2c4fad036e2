"""Bounded download of a map (room document) for VDA 5050 ``downloadMap``.

http and https only (redirects too), at most ``max_bytes``, within ``timeout_s`` overall, and
the ``mapHash`` checked when given. Every failure is a :class:`MapActionError` naming the
VDA 5050 error type to report.
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import time
import urllib.error
import urllib.request
from typing import Any
from urllib.parse import urlsplit

from roompose.errors import MapActionError

SCHEMES = ("http", "https")
_CHUNK = 64 * 1024
DOWNLOAD_FAILED = "MAP_DOWNLOAD_FAILED"
HASH_MISMATCH = "MAP_HASH_MISMATCH"


class _HttpOnlyRedirects(urllib.request.HTTPRedirectHandler):
    # urllib would follow a redirect to ftp:// as well; a map server has no business there.
    def redirect_request(self, req: Any, fp: Any, code: int, msg: str, headers: Any, newurl: str) -> Any:
        if urlsplit(newurl).scheme not in SCHEMES:
            raise MapActionError(DOWNLOAD_FAILED, f"redirect to a non-http(s) URL refused: {newurl}")
        return super().redirect_request(req, fp, code, msg, headers, newurl)


def check_link(url: str) -> None:
    parts = urlsplit(url)
    if parts.scheme not in SCHEMES or not parts.hostname:
        raise MapActionError(
            DOWNLOAD_FAILED, f"mapDownloadLink must be an http:// or https:// URL: {url!r}"
        )


def check_hash(data: bytes, expected: str) -> None:
    """``mapHash``: ``ALGO:HEX`` (``sha256:…``, ``sha512:…``, any hashlib algorithm) or a bare
    hex digest, read as SHA-256 (VDA 5050 does not fix the algorithm)."""
    algo, sep, digest = expected.strip().partition(":")
    if not sep:
        algo, digest = "sha256", algo
    algo = algo.lower().replace("-", "")
    if algo not in hashlib.algorithms_available:
        raise MapActionError(HASH_MISMATCH, f"mapHash algorithm {algo!r} is unknown")
    got = hashlib.new(algo, data).hexdigest()
    if not hmac.compare_digest(got, digest.strip().lower()):
        raise MapActionError(HASH_MISMATCH, f"mapHash mismatch: the download's {algo} is {got}")


def fetch_blocking(url: str, *, max_bytes: int, timeout_s: float) -> bytes:
    check_link(url)
    deadline = time.monotonic() + timeout_s
    opener = urllib.request.build_opener(_HttpOnlyRedirects())
    req = urllib.request.Request(url, headers={"Accept": "application/json"})
    try:
        with opener.open(req, timeout=timeout_s) as resp:
            length = resp.headers.get("Content-Length")
            if length is not None and length.isdigit() and int(length) > max_bytes:
                raise MapActionError(
                    DOWNLOAD_FAILED, f"the map is {int(length)} bytes, more than the {max_bytes} allowed"
                )
            buf = bytearray()
            while True:
                if time.monotonic() > deadline:
                    raise MapActionError(DOWNLOAD_FAILED, f"the download took more than {timeout_s:g} s")
                chunk = resp.read(_CHUNK)
                if not chunk:
                    break
                buf += chunk
                if len(buf) > max_bytes:
                    raise MapActionError(
                        DOWNLOAD_FAILED, f"the map is more than the {max_bytes} bytes allowed"
                    )
            return bytes(buf)
    except MapActionError:
        raise
    except urllib.error.HTTPError as exc:
        raise MapActionError(DOWNLOAD_FAILED, f"the map server answered {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        raise MapActionError(DOWNLOAD_FAILED, f"map server unreachable: {reason}") from None


async def fetch(url: str, *, max_bytes: int, timeout_s: float, map_hash: str | None = None) -> bytes:
    """Download in a worker thread (the event loop never blocks), hash-checked when asked."""
    check_link(url)
    try:
        data = await asyncio.wait_for(
            asyncio.to_thread(fetch_blocking, url, max_bytes=max_bytes, timeout_s=timeout_s),
            timeout_s + 1.0,
        )
    except TimeoutError:
        raise MapActionError(DOWNLOAD_FAILED, f"the download took more than {timeout_s:g} s") from None
    if map_hash:
        check_hash(data, map_hash)
    return data


__all__ = ["DOWNLOAD_FAILED", "HASH_MISMATCH", "check_hash", "check_link", "fetch", "fetch_blocking"]
