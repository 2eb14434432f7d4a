// The out-of-domain warning at the top of the image viewer, the frame viewer and the timeline (issue 38): shown
// when the prediction's validated-domain check (a video's: any sampled frame) says outside.

/** Show or hide #domain-banner for ``check`` (a prediction's ``domain``: in_domain, summary; may be null). */
export function showDomainBanner(check) {
  const box = document.getElementById("domain-banner");
  if (!box) return;
  const outside = Boolean(check) && check.in_domain === false;
  box.hidden = !outside;
  box.textContent = outside
    ? `Warning: ${check.summary}. The model was not validated on input like this: treat its map as unverified.`
    : "";
}
