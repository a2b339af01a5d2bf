"""Pictures and files a person opens: previews, maps, timelines, reports."""
