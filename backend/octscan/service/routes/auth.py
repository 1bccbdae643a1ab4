"""Login and logout (the console's token cookie), who is calling, and the control lease."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, Response

from octscan.service.answers import LeaseState, LoginAnswer, LogoutAnswer, WhoAmI
from octscan.service.deps import TOKEN_COOKIE, LeaseDep, Operator, RuntimeDep, Viewer, principal_of
from octscan.service.routes import _Route, answers
from octscan.service.schemas import LeaseRequest, LoginRequest

router = APIRouter(route_class=_Route)


@router.post("/api/login", **answers(LoginAnswer))
def login(request: Request, body: LoginRequest, response: Response) -> dict[str, Any]:
    """Check a token and keep it in an HttpOnly cookie (the console's login)."""
    who = principal_of(request.app.state, body.token)
    if who is None:
        raise HTTPException(401, "unknown token")
    response.set_cookie(TOKEN_COOKIE, body.token, httponly=True, samesite="strict")
    return {"name": who.name, "role": who.role.name.lower()}


@router.post("/api/logout", **answers(LogoutAnswer))
def logout(response: Response) -> dict[str, Any]:
    response.delete_cookie(TOKEN_COOKIE)
    return {"logged_out": True}


@router.get("/api/whoami", **answers(WhoAmI))
def whoami(lease: LeaseDep, who: Viewer) -> dict[str, Any]:
    return {"name": who.name, "role": who.role.name.lower(), "id": who.id or f"name:{who.name}",
            "lease": lease.state()}  # fmt: skip


@router.get("/api/lease", **answers(LeaseState))
def get_lease(lease: LeaseDep, _: Viewer) -> dict[str, Any]:
    """Who holds the control lease, and how old its enable signal is."""
    return lease.state()


@router.post("/api/lease", **answers(LeaseState))
def take_lease(
    runtime: RuntimeDep, lease: LeaseDep, who: Operator, body: LeaseRequest | None = None
) -> dict[str, Any]:
    """Take the control lease (409 if another holds it, unless ``takeover``)."""
    b = body or LeaseRequest()
    before = lease.state()
    state = lease.acquire(who, takeover=b.takeover, deadman=b.deadman)
    if before["holder_id"] is not None and before["holder_id"] != state["holder_id"]:
        runtime.lease_lost(f"control taken over by {who.name!r} from {before['holder']!r}")
    elif before["holder_id"] is not None and before["deadman"] and not b.deadman:
        # Never silently: the scan that ran under the dead-man pauses, as on a takeover.
        reason = f"the dead-man was switched off by {who.name!r}"
        runtime.event("lease", reason)
        runtime.lease_lost(reason)
    runtime.event("lease", f"control lease taken by {who.name!r}"
                           + ("" if b.deadman else " (no dead-man)"))  # fmt: skip
    return state


@router.delete("/api/lease", **answers(LeaseState))
def drop_lease(runtime: RuntimeDep, lease: LeaseDep, who: Operator) -> dict[str, Any]:
    held = lease.holds(who)
    state = lease.release(who)
    if held:
        runtime.lease_lost(f"control lease released by {who.name!r}")
    return state
